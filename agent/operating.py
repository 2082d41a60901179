"""Operating time on board: per UTC hour, the seconds with samples (ignition on), the
seconds with the engine running (fuel flowing) and the fuel used.

Cycles alone cannot tell how long a machine ran: operation that matches no cycle is
not reported. ``OperatingMeter`` integrates every sample interval instead, so the
office gets exact operating hours, unspecified time and total fuel.

- An interval between two consecutive samples counts if it is at most ``max_gap``
  seconds long: a longer silence is the logger (the ignition) off, not operation.
- The engine runs where the fuel rate at the interval's start is above zero; fuel is
  the trapezoidal integral of the fuel rate, as the cycles' fuel.
- Samples whose time does not increase are dropped and NaN fuel rates hold the last
  valid value, as in the identifier's preprocessing.
- An interval belongs to the hour of its start. The result does not depend on how the
  stream is chunked (tested).

``report()`` gives the (hour, logged_s, engine_s, fuel_l) of every hour touched since
the last report, with the values so far (a later report of an hour replaces it), and
forgets the hours that are over: memory is bounded by the reporting interval.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["OperatingMeter", "MAX_GAP"]

#: s: a longer interval without samples is not operating time (logger or ignition off)
MAX_GAP = 5.0
#: chunks of at most this many samples are integrated sample by sample (same result)
SMALL = 16


class OperatingMeter:
    def __init__(self, max_gap: float = MAX_GAP) -> None:
        self.max_gap = float(max_gap)
        self._t = -math.inf          # last kept sample
        self._fr = math.nan          # its fuel rate (l/h), held over gaps
        self._hours: dict[int, list[float]] = {}   # hour -> [logged_s, engine_s, fuel_l]

    def update(self, t: np.ndarray, fuel_rate: np.ndarray) -> None:
        """A chunk of samples: absolute times (Unix s) and fuel rates (l/h)."""
        t = np.asarray(t, dtype=np.float64)
        if not t.shape[0]:
            return
        fr = np.asarray(fuel_rate, dtype=np.float64)
        if t.shape[0] <= SMALL:      # a live source's sample or few: no numpy overhead
            for ti, fi in zip(t.tolist(), fr.tolist(), strict=True):
                self._sample(ti, fi)
            return
        prev = np.fmax.accumulate(np.concatenate(([self._t], t[:-1])))   # NaN: skipped
        keep = t > prev
        if not keep.all():
            t, fr = t[keep], fr[keep]
            if not t.shape[0]:
                return
        if np.isnan(fr).any():        # hold the last valid rate (0 before the first)
            idx = np.where(np.isnan(fr), 0, np.arange(1, fr.shape[0] + 1))
            np.maximum.accumulate(idx, out=idx)
            fr = np.concatenate(([0.0 if math.isnan(self._fr) else self._fr], fr))[idx]
        tt = np.concatenate(([self._t], t))
        ff = np.concatenate(([0.0 if math.isnan(self._fr) else self._fr], fr))
        self._t, self._fr = float(t[-1]), float(fr[-1])
        dt = np.diff(tt)
        ok = np.isfinite(tt[:-1]) & (dt > 0) & (dt <= self.max_gap)
        if not ok.any():
            return
        t0, dt, f0, f1 = tt[:-1][ok], dt[ok], ff[:-1][ok], ff[1:][ok]
        hour = (np.floor(t0 / 3600.0) * 3600.0).astype(np.int64)
        keys, inv = np.unique(hour, return_inverse=True)
        logged = np.bincount(inv, weights=dt)
        engine = np.bincount(inv, weights=dt * (f0 > 0))
        fuel = np.bincount(inv, weights=0.5 * (f0 + f1) * dt / 3600.0)
        for k, h in enumerate(keys.tolist()):
            acc = self._hours.setdefault(h, [0.0, 0.0, 0.0])
            acc[0] += float(logged[k])
            acc[1] += float(engine[k])
            acc[2] += float(fuel[k])

    def _sample(self, t: float, fr: float) -> None:
        """One sample, as update() does for many."""
        if not t > self._t:           # repeated, backward or NaN time: dropped
            return
        f0 = 0.0 if math.isnan(self._fr) else self._fr
        f1 = f0 if math.isnan(fr) else fr
        dt = t - self._t
        if math.isfinite(self._t) and dt <= self.max_gap:
            acc = self._hours.setdefault(int(math.floor(self._t / 3600.0) * 3600), [0.0, 0.0, 0.0])
            acc[0] += dt
            acc[1] += dt if f0 > 0 else 0.0
            acc[2] += 0.5 * (f0 + f1) * dt / 3600.0
        self._t, self._fr = t, f1

    def report(self) -> list[tuple[int, float, float, float]]:
        """(hour, logged_s, engine_s, fuel_l) of the hours touched since the last report,
        values so far; the hours before the current one are then forgotten."""
        out = [(h, round(v[0], 3), round(v[1], 3), round(v[2], 6))
               for h, v in sorted(self._hours.items())]
        current = math.floor(self._t / 3600.0) * 3600 if math.isfinite(self._t) else None
        for h in [h for h in self._hours if h != current]:   # over: reported for good
            del self._hours[h]
        return out
