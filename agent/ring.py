"""A bounded on-board ring of raw signals, so the office can fetch a recent cycle's
samples (driving cycles for development, the paper's second motivation).

Keeps the last ``seconds`` of cleaned samples and the time span of each recent cycle;
memory is bounded by ``seconds`` times the sample rate (10 minutes at 50 Hz: about
2 MB). Thread-safe: the Zenoh worker reads while the main loop writes.
"""

from __future__ import annotations

import threading
from collections import OrderedDict, deque

import numpy as np

from shared import wire
from shared.signals import Samples

__all__ = ["SignalRing"]

COLUMNS = ("t", "shaft_speed", "direction", "gear", "lift_angle", "tilt_angle", "ls_pressure",
           "fuel_rate")


class SignalRing:
    def __init__(self, seconds: float = 600.0, max_cycles: int = 1000) -> None:
        self.seconds = seconds
        self.max_cycles = max_cycles
        self._chunks: deque[tuple[float, float, dict[str, np.ndarray]]] = deque()
        self._cycles: OrderedDict[int, tuple[float, float]] = OrderedDict()
        self._lock = threading.Lock()

    def add(self, s: Samples, offset: float) -> None:
        """Keep a chunk (times made absolute with ``offset``)."""
        if not len(s):
            return
        cols = {c: np.asarray(getattr(s, c), dtype=np.float64) for c in COLUMNS}
        cols["t"] = cols["t"] + offset
        with self._lock:
            self._chunks.append((float(cols["t"][0]), float(cols["t"][-1]), cols))
            horizon = float(cols["t"][-1]) - self.seconds
            while self._chunks and self._chunks[0][1] < horizon:
                self._chunks.popleft()

    def cycle(self, seq: int, start: float, end: float) -> None:
        with self._lock:
            self._cycles[seq] = (start, end)
            while len(self._cycles) > self.max_cycles:
                self._cycles.popitem(last=False)

    def get(self, machine: str, seq: int) -> wire.CycleSignals | None:
        """The samples of cycle ``seq`` if they are all still on board."""
        with self._lock:
            span = self._cycles.get(seq)
            if span is None or not self._chunks or self._chunks[0][0] > span[0]:
                return None
            start, end = span
            parts = [c for t0, t1, c in self._chunks if t1 >= start and t0 <= end]
        cols = {k: np.concatenate([p[k] for p in parts]) for k in COLUMNS}
        sel = (cols["t"] >= start) & (cols["t"] <= end)
        return wire.CycleSignals(wire.SCHEMA_VERSION, machine, seq, start, end, list(COLUMNS),
                                 [cols[k][sel].tolist() for k in COLUMNS])
