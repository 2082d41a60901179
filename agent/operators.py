"""Who was driving: the operator column's changes, so each cycle names its operator.

``OperatorTrack.update(t, ops)`` takes a chunk's raw times and its operator column
(coded, :class:`shared.signals.OperatorColumn`) and keeps the (time, name) of each
change, the last ``KEEP`` of them (bounded memory); ``at(t)`` names the operator at
time ``t``. A change is stamped at its sample's time, or at the previous change's if
that is later (repeated or backward timestamps), so the record stays ordered. A change
is a change of code (each name has one code), found by numpy over 4 bytes a row. An
empty cell is a gap, as in the sensor columns: the operator stays who it was (nobody
before the first name).
"""

from __future__ import annotations

import numpy as np

from shared.signals import OperatorColumn

__all__ = ["OperatorTrack"]

#: changes kept: a cycle starts well within the last few operator changes (a chunk of a
#: batch identification can hold many: a log of one driver per minute over 17 hours)
KEEP = 1024


class OperatorTrack:
    def __init__(self) -> None:
        self._log: list[tuple[float, str]] = []

    def update(self, t: np.ndarray, ops: OperatorColumn) -> None:
        rows = np.flatnonzero(ops.codes >= 0)          # the cells with a name
        if not rows.shape[0]:
            return
        codes = ops.codes[rows]
        last = self._log[-1][1] if self._log else None
        idx = [0] if last is None or ops.name(int(rows[0])) != last else []
        idx += (np.flatnonzero(codes[1:] != codes[:-1]) + 1).tolist()
        for j in idx[-KEEP:]:
            k = int(rows[j])
            self._add(float(t[k]), ops.name(k))

    def _add(self, t: float, name: str) -> None:
        if self._log and not t > self._log[-1][0]:   # NaN, repeated or backward time
            t = self._log.pop()[0]
            if self._log and self._log[-1][1] == name:
                return
        self._log.append((t, name))
        if len(self._log) > KEEP:
            del self._log[0]

    def at(self, t: float) -> str | None:
        cur = None
        for t0, name in self._log:
            if t0 > t:
                break
            cur = name
        return cur or None
