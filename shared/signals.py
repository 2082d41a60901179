"""The sensor-log contract (SPEC section 1) and the in-memory sample chunk.

A :class:`Samples` chunk is a set of equally long 1-D numpy arrays, one per
column. Streaming stages take chunks of any length, including zero.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ["REQUIRED_COLUMNS", "OPTIONAL_COLUMNS", "SENSOR_COLUMNS", "Samples", "EPOCH_THRESHOLD"]

#: Columns every log must have, with their unit, in contract order.
REQUIRED_COLUMNS: dict[str, str] = {
    "t": "s",
    "shaft_speed": "rad/s",
    "direction": "-",
    "gear": "-",
    "lift_angle": "deg",
    "tilt_angle": "deg",
    "ls_pressure": "bar",
    "fuel_rate": "l/h",
}
#: Optional columns. ``lift_pressure`` is a reference sensor only: never used to identify.
OPTIONAL_COLUMNS: dict[str, str] = {"lift_pressure": "bar", "operator": "-"}
#: Columns where NaN / empty means a data gap rather than an error.
SENSOR_COLUMNS = tuple(c for c in REQUIRED_COLUMNS if c != "t") + ("lift_pressure",)
#: ``t`` values above this are Unix epoch seconds, below it relative to the log start.
EPOCH_THRESHOLD = 1e9


@dataclass(slots=True)
class Samples:
    """One chunk of samples; every array has shape (n,).

    Units: t s, shaft_speed rad/s (magnitude), direction -1/0/1, gear 0-4,
    lift_angle and tilt_angle deg, ls_pressure bar, fuel_rate l/h.
    """

    t: np.ndarray
    shaft_speed: np.ndarray
    direction: np.ndarray
    gear: np.ndarray
    lift_angle: np.ndarray
    tilt_angle: np.ndarray
    ls_pressure: np.ndarray
    fuel_rate: np.ndarray
    lift_pressure: np.ndarray | None = None
    operator: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def slice(self, start: int, stop: int) -> Samples:
        """Rows ``start:stop`` as a new chunk (views, no copy)."""
        kw = {}
        for f in fields(self):
            a = getattr(self, f.name)
            kw[f.name] = None if a is None else a[start:stop]
        return Samples(**kw)

    def chunks(self, size: int):
        """Yield consecutive chunks of ``size`` rows (the last may be shorter)."""
        n = len(self)
        for i in range(0, n, size):
            yield self.slice(i, min(i + size, n))

    @staticmethod
    def concat(parts: list[Samples]) -> Samples:
        kw = {}
        for f in fields(Samples):
            arrs = [getattr(p, f.name) for p in parts]
            kw[f.name] = None if any(a is None for a in arrs) else np.concatenate(arrs)
        return Samples(**kw)
