"""Who was driving: the operator column's changes, so each cycle names its operator.

``OperatorTrack.update(t, names)`` takes a chunk's raw times and operator names and
keeps the (time, name) of each change, the last ``KEEP`` of them (bounded memory);
``at(t)`` names the operator at time ``t``. A change is stamped at its sample's time,
or at the previous change's if that is later (repeated or backward timestamps), so the
record stays ordered. Fixed-width name columns (as the log reader makes them) are
compared row by row in C where the extension was built.
"""

from __future__ import annotations

import numpy as np

from agent.accel import core

_c = core("agent.events._fastdetect")   # None: not built, or LOADER_PUREPYTHON

__all__ = ["OperatorTrack"]

#: changes kept: a cycle starts well within the last few operator changes
KEEP = 64


def _changes(names: np.ndarray) -> list[int]:
    """Indices k >= 1 where names[k] != names[k - 1]."""
    if _c is not None and names.dtype.kind in "US" and names.flags.c_contiguous:
        return _c.changes(names.view(np.uint8), names.dtype.itemsize)
    return (np.flatnonzero(names[1:] != names[:-1]) + 1).tolist()


class OperatorTrack:
    def __init__(self) -> None:
        self._log: list[tuple[float, str]] = []

    def update(self, t: np.ndarray, names: np.ndarray) -> None:
        if not names.shape[0]:
            return
        last = self._log[-1][1] if self._log else None
        idx = [0] if last is None or names[0] != last else []
        idx += _changes(names)
        for k in idx[-KEEP:]:
            name = names[k]
            self._add(float(t[k]), "" if name is None else str(name))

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
