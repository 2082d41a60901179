"""A bounded on-board ring of raw signals, so the office can fetch a recent cycle's
samples (driving cycles for development, the paper's second motivation).

Keeps the last ``seconds`` of raw samples (in blocks, so a live source's one-sample
chunks cost no more than their values) and the time span of each recent cycle; memory
is bounded by ``seconds`` times the sample rate (10 minutes at 50 Hz: about 2 MB).
Thread-safe: the Zenoh worker reads while the main loop writes.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np

from agent.history import History
from shared import wire
from shared.signals import COLUMNS, Samples

__all__ = ["SignalRing"]



class SignalRing:
    def __init__(self, seconds: float = 600.0, max_cycles: int = 1000) -> None:
        self.seconds = seconds
        self.max_cycles = max_cycles
        self._hist = History(dict.fromkeys(COLUMNS, np.float64))
        self._cycles: OrderedDict[int, tuple[float, float]] = OrderedDict()
        self._lock = threading.Lock()

    def add(self, s: Samples, offset: float) -> None:
        """Keep a chunk (times made absolute with ``offset``)."""
        if not len(s):
            return
        cols = {c: np.asarray(getattr(s, c), dtype=np.float64) for c in COLUMNS}
        cols["t"] = cols["t"] + offset
        with self._lock:
            self._hist.append(cols)
            self._hist.drop_before(float(cols["t"][-1]) - self.seconds)

    def cycle(self, seq: int, start: float, end: float) -> None:
        with self._lock:
            self._cycles[seq] = (start, end)
            while len(self._cycles) > self.max_cycles:
                self._cycles.popitem(last=False)

    def get(self, machine: str, seq: int) -> wire.CycleSignals | None:
        """The samples of cycle ``seq`` if they are all still on board."""
        with self._lock:
            span = self._cycles.get(seq)
            first = self._hist.first_t()
            if span is None or first is None or first > span[0]:
                return None
            start, end = span
            cols = self._hist.columns(start, end, COLUMNS)
        return wire.CycleSignals(wire.SCHEMA_VERSION, machine, seq, start, end, list(COLUMNS),
                                 [c.tolist() for c in cols])
