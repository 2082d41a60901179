"""First streaming stage: clean samples and derive the vehicle velocity.

- Repeated (or backwards) timestamps: the later sample is dropped.
- NaN sensor cells are gaps: the last valid value is held (carried across chunks);
  before the first valid value a channel reads 0.
- v = direction * shaft_speed * metres_per_shaft_rad (section 3.2). With neutral
  selected (direction 0) the shaft still turns while the machine coasts or rolls: v
  keeps the sign of the direction last selected (a coasting machine goes on the way it
  went; one that rolls back in neutral passes through standstill first, which the
  detector's reversal candidates catch, as with forward selected). Before any direction
  was selected v is 0. (``neutral_coasting`` false: v = 0 in neutral, as published.)
- Cumulative signed distance (m) and fuel (l) by the trapezoidal rule, so any
  cycle's r (equation 7) and fuel are differences of two cumulative values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.signals import OperatorColumn, Samples

__all__ = ["Clean", "Kept", "Preprocessor"]

_CHANNELS = ("shaft_speed", "direction", "lift_angle", "tilt_angle", "ls_pressure", "fuel_rate")


@dataclass(slots=True)
class Clean:
    """A cleaned chunk; arrays of shape (n,). dist in m, fuel in l (cumulative)."""

    t: np.ndarray
    v: np.ndarray
    direction: np.ndarray
    lift: np.ndarray
    tilt: np.ndarray
    pls: np.ndarray
    dist: np.ndarray
    fuel: np.ndarray
    operator: OperatorColumn | None

    def __len__(self) -> int:
        return int(self.t.shape[0])


@dataclass(slots=True)
class Kept:
    """What the identifier keeps of a cleaned chunk (the front ends' output): the load
    estimator's signals, the idle codes of rules (1)-(2) (1 boom and bucket at rest, 2
    also standing still, 0 otherwise) and the cumulative fuel (l) at the chunk's last
    sample (NaN for an empty chunk)."""

    t: np.ndarray
    lift: np.ndarray
    pls: np.ndarray
    steady: np.ndarray
    fuel_end: float

    def __len__(self) -> int:
        return int(self.t.shape[0])


def _ffill(a: np.ndarray, last: float) -> tuple[np.ndarray, float]:
    """Forward-fill NaNs, seeded with ``last`` (NaN if none yet)."""
    bad = np.isnan(a)
    if not bad.any():
        return a, float(a[-1])
    idx = np.where(bad, 0, np.arange(1, a.shape[0] + 1))
    np.maximum.accumulate(idx, out=idx)
    ext = np.concatenate(([last], a))
    out = ext[idx]
    return out, float(out[-1])


class Preprocessor:
    """Stateful cleaner; ``update(chunk) -> Clean`` for chunks of any size."""

    def __init__(self, metres_per_shaft_rad: float, neutral_coasting: bool = True) -> None:
        self.k = float(metres_per_shaft_rad)
        self.coast = neutral_coasting
        self.reset()

    def reset(self) -> None:
        self._last_t = -np.inf
        self._last = {c: np.nan for c in _CHANNELS}
        self._v = 0.0
        self._fuel_rate = 0.0
        self._dist = 0.0
        self._fuel = 0.0
        self._sel = 0.0      # the direction last selected (non-zero), 0 before any

    def update(self, s: Samples) -> Clean:
        t = s.t
        n = t.shape[0]
        if n and not (t[0] > self._last_t and (n == 1 or bool(np.all(t[1:] > t[:-1])))):
            prev = np.concatenate(([self._last_t], np.maximum.accumulate(t)[:-1]))
            keep = t > prev
            s = s.take(keep)
            t = s.t
            n = t.shape[0]
        if n == 0:
            e = np.empty(0)
            return Clean(e, e, e, e, e, e, e, e, None)
        ch = {}
        for c in _CHANNELS:
            a, last = _ffill(getattr(s, c), self._last[c])
            self._last[c] = last
            ch[c] = a
        shaft = np.nan_to_num(ch["shaft_speed"], nan=0.0)
        direction = np.nan_to_num(ch["direction"], nan=0.0)
        if self.coast:
            # neutral holds the direction last selected (see the module docstring)
            nz = np.where(direction != 0, np.arange(1, n + 1), 0)
            np.maximum.accumulate(nz, out=nz)
            direction = np.concatenate(([self._sel], direction))[nz]
            self._sel = float(direction[-1])
        v = direction * shaft * self.k
        fr = np.nan_to_num(ch["fuel_rate"], nan=0.0)
        dt = np.diff(t, prepend=self._last_t if np.isfinite(self._last_t) else t[0])
        vprev = np.concatenate(([self._v], v[:-1]))
        fprev = np.concatenate(([self._fuel_rate], fr[:-1]))
        dist = self._dist + np.cumsum(0.5 * (v + vprev) * dt)
        fuel = self._fuel + np.cumsum(0.5 * (fr + fprev) * dt) / 3600.0
        self._last_t = float(t[-1])
        self._v = float(v[-1])
        self._fuel_rate = float(fr[-1])
        self._dist = float(dist[-1])
        self._fuel = float(fuel[-1])
        return Clean(
            t=t, v=v, direction=direction,
            lift=np.nan_to_num(ch["lift_angle"], nan=0.0),
            tilt=np.nan_to_num(ch["tilt_angle"], nan=0.0),
            pls=np.nan_to_num(ch["ls_pressure"], nan=0.0),
            dist=dist, fuel=fuel, operator=s.operator,
        )
