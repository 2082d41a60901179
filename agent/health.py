"""Sensor health: findings that say when the signals cannot be trusted (docs/health.md).

Streams beside the identifier (agent/identifier.py feeds it every chunk) in bounded
memory: the log is judged in windows of ``[health] window`` s aligned on t, each window
reduced to a few numbers per signal (range, NaN count, readings out of bounds, jumps
faster than the sensor can move), and the rules run on the windows in time order. So
any chunking gives the same findings. ``update(chunk) -> list[Finding]`` returns the
findings raised by the chunk, ``flush()`` those of the last window; each finding is
logged once on stderr (logger ``agent.health``) when it is raised.

A signal is judged flat, or out of its range, only in windows of work: the engine
above idle (mean fuel rate above ``fuel_work`` and ``idle_factor`` x the lowest window
mean seen with the engine running) and at least ``work_signals`` of the
*other* signals moving, none of them under a finding, so a parked machine is never
"stuck" and one broken signal does not vouch for another.
"""

from __future__ import annotations

import logging
import math
from collections import deque

import msgspec
import numpy as np

from shared.profile import HealthParams, MachineProfile
from shared.signals import Samples

__all__ = ["FAULTS", "Finding", "Health", "JUDGED", "RESTS_ON"]

log = logging.getLogger("agent.health")

#: the log columns the rules judge
JUDGED = ("lift_angle", "tilt_angle", "ls_pressure", "fuel_rate", "shaft_speed")
#: the fault words of a finding (docs/health.md)
FAULTS = ("flat", "range", "gear", "spike", "dropout", "sign")
#: which estimate of a cycle rests on which signals: a cycle overlapping a finding on
#: one of them has that estimate null
RESTS_ON = {"load": ("ls_pressure", "lift_angle"), "distance": ("shaft_speed", "direction")}

#: the findings kept (``Health.findings``): beyond, the oldest closed one is dropped (it
#: was logged when raised), so a sensor flapping for weeks of ``run`` stays bounded
MAX_FINDINGS = 4096

#: a window is out of bounds when more than this share of its readings are (a single
#: spike is not: that is the spike rule's)
OUT_SHARE = 0.2

#: s: a fill's direction is the one the machine last moved in, at most this long before
FILL_MOVED = 10.0

_ANGLES = ("lift_angle", "tilt_angle")
_SPIKED = ("lift_angle", "tilt_angle", "shaft_speed")
_KEYS = {"lift_angle": "lift", "tilt_angle": "tilt", "ls_pressure": "pressure",
         "fuel_rate": "fuel", "shaft_speed": "speed"}
_UNITS = {"lift_angle": "deg", "tilt_angle": "deg", "ls_pressure": "bar", "fuel_rate": "l/h",
          "shaft_speed": "m/s"}


class Finding(msgspec.Struct, kw_only=True):
    """One finding (a line of ``identify --health``): ``signal`` a log column, ``fault``
    one of FAULTS, ``start`` s (the log's t) since when, ``end`` s when it cleared (None:
    open), ``detail`` the evidence in words."""

    signal: str
    fault: str
    start: float
    end: float | None
    detail: str


class _Win:
    """One window's reduction (only sums, counts, minima and maxima: parts merge)."""

    __slots__ = ("k", "t0", "t1", "n", "nan", "lo", "hi", "out", "jumps", "fuel_sum",
                 "moving", "fast", "fills")

    def __init__(self, k: int) -> None:
        self.k = k
        self.t0 = math.inf
        self.t1 = -math.inf
        self.n = 0
        self.nan = dict.fromkeys(JUDGED, 0)
        self.lo = dict.fromkeys(JUDGED, math.inf)
        self.hi = dict.fromkeys(JUDGED, -math.inf)
        self.out = dict.fromkeys(JUDGED, 0)
        self.jumps = dict.fromkeys(_SPIKED, 0)
        self.fuel_sum = 0.0
        self.moving = 0          # samples moving (speed above speed_move)
        self.fast = 0            # of them, faster than their gear allows
        self.fills: list[tuple[float, int]] = []   # (t, direction) of each fill


class _Track:
    """A signal's span since its last healthy one (flat and range)."""

    __slots__ = ("lo", "hi", "work", "since", "wlo", "whi")

    def __init__(self) -> None:
        self.lo, self.hi, self.work, self.since = math.inf, -math.inf, 0.0, math.nan
        self.wlo, self.whi = math.inf, -math.inf     # over the windows of work only


class Health:
    """The health rules over one stream of samples (see the module docstring)."""

    def __init__(self, profile: MachineProfile) -> None:
        self.profile = profile
        self.p: HealthParams = profile.health
        self.findings: list[Finding] = []
        self._open: dict[tuple[str, str], Finding] = {}
        self._win: _Win | None = None
        self._track = {s: _Track() for s in JUDGED}
        self._outrun = dict.fromkeys(JUDGED, 0)
        self._gearrun = 0
        n_spk = max(1, math.ceil(self.p.spike_time / self.p.window))
        n_drop = max(1, math.ceil(self.p.dropout_time / self.p.window))
        self._spk: dict[str, deque[tuple[float, int]]] = {
            s: deque(maxlen=n_spk) for s in _SPIKED}
        self._drop: dict[str, deque[tuple[float, int, int]]] = {
            s: deque(maxlen=n_drop) for s in JUDGED}
        self._fills: deque[tuple[float, int]] = deque(maxlen=self.p.fills)
        # sample-to-sample carry: the last finite reading of each spiked signal, the
        # direction last moving, the tilt a fill's rate is taken from
        self._last: dict[str, tuple[float, float]] = {}
        self._dir = 0
        self._moved = -math.inf
        self._idle = math.inf      # l/h: the lowest window mean of the engine running
        self._crowd = True     # the tilt was last above fill_tilt: not armed
        self._new: list[Finding] = []

    def reset(self) -> None:
        self.__init__(self.profile)  # type: ignore[misc]

    # -- streaming -------------------------------------------------------------------
    def update(self, chunk: Samples) -> list[Finding]:
        if len(chunk):
            self._reduce(chunk)
        out, self._new = self._new, []
        return out

    def flush(self) -> list[Finding]:
        if self._win is not None:
            self._judge(self._win)
            self._win = None
        out, self._new = self._new, []
        return out

    def suspect(self, t0: float, t1: float) -> list[str]:
        """The signals with a finding overlapping [t0, t1], sorted."""
        return sorted({f.signal for f in self.findings
                       if f.start <= t1 and (f.end is None or f.end >= t0)})

    # -- reduction -------------------------------------------------------------------
    def _reduce(self, c: Samples) -> None:
        p = self.p
        t = np.asarray(c.t, dtype=float)
        mps = self.profile.metres_per_shaft_rad
        sig = {"lift_angle": np.asarray(c.lift_angle, float),
               "tilt_angle": np.asarray(c.tilt_angle, float),
               "ls_pressure": np.asarray(c.ls_pressure, float),
               "fuel_rate": np.asarray(c.fuel_rate, float),
               "shaft_speed": np.asarray(c.shaft_speed, float) * mps}
        k = np.floor(t / p.window).astype(np.int64)
        starts = np.concatenate(([0], np.flatnonzero(np.diff(k)) + 1))
        bounds = {"lift_angle": (-p.angle_max, p.angle_max),
                  "tilt_angle": (-p.angle_max, p.angle_max),
                  "ls_pressure": (p.pressure_min, p.pressure_max),
                  "fuel_rate": (-1.0, p.fuel_max), "shaft_speed": (-0.1, p.speed_max)}
        per: dict[str, dict[str, np.ndarray]] = {}
        for s, x in sig.items():
            fin = np.isfinite(x)
            lo, hi = bounds[s]
            per[s] = {"nan": np.add.reduceat(~fin, starts),
                      "lo": np.fmin.reduceat(np.where(fin, x, np.inf), starts),
                      "hi": np.fmax.reduceat(np.where(fin, x, -np.inf), starts),
                      "out": np.add.reduceat(fin & ((x < lo) | (x > hi)), starts)}
        for s in _SPIKED:
            per[s]["jumps"] = np.add.reduceat(self._jumps(s, t, sig[s]), starts)
        fuel = sig["fuel_rate"]
        fuel_sum = np.add.reduceat(np.where(np.isfinite(fuel), fuel, 0.0), starts)
        v = sig["shaft_speed"]
        moving = v > p.speed_move
        gear = np.asarray(c.gear, float)
        g = np.clip(np.nan_to_num(gear, nan=0.0), 0, len(p.gear_speed)).astype(int)
        top = np.asarray((math.inf,) + tuple(p.gear_speed))[g]
        fast = moving & (g > 0) & (v > top)
        n_mov = np.add.reduceat(moving, starts)
        n_fast = np.add.reduceat(fast, starts)
        fills = self._find_fills(t, sig, np.asarray(c.direction, float))
        t0s = t[starts]
        t1s = t[np.append(starts[1:], len(t)) - 1]
        ns = np.diff(np.append(starts, len(t)))
        fi = 0
        for j, kk in enumerate(k[starts].tolist()):
            if self._win is not None and self._win.k != kk:
                self._judge(self._win)
                self._win = None
            w = self._win if self._win is not None else _Win(kk)
            self._win = w
            w.t0 = min(w.t0, float(t0s[j]))
            w.t1 = max(w.t1, float(t1s[j]))
            w.n += int(ns[j])
            for s in JUDGED:
                d = per[s]
                w.nan[s] += int(d["nan"][j])
                w.lo[s] = min(w.lo[s], float(d["lo"][j]))
                w.hi[s] = max(w.hi[s], float(d["hi"][j]))
                w.out[s] += int(d["out"][j])
                if s in w.jumps:
                    w.jumps[s] += int(d["jumps"][j])
            w.fuel_sum += float(fuel_sum[j])
            w.moving += int(n_mov[j])
            w.fast += int(n_fast[j])
            end = float(t1s[j])
            while fi < len(fills) and fills[fi][0] <= end:
                w.fills.append(fills[fi])
                fi += 1

    def _jumps(self, s: str, t: np.ndarray, x: np.ndarray) -> np.ndarray:
        """1 where a reading jumped from the last finite one faster than the sensor can
        move (rate * dt + step), else 0; the carry makes it chunk-invariant."""
        p = self.p
        rate, step = {"lift_angle": (p.lift_rate, p.lift_step),
                      "tilt_angle": (p.tilt_rate, p.tilt_step),
                      "shaft_speed": (p.speed_rate, p.speed_step)}[s]
        fin = np.flatnonzero(np.isfinite(x))
        out = np.zeros(len(x), dtype=np.int64)
        if not len(fin):
            return out
        tf, xf = t[fin], x[fin]
        if s in self._last:
            tp, xp = self._last[s]
            tf0, xf0 = np.concatenate(([tp], tf)), np.concatenate(([xp], xf))
        else:
            tf0, xf0 = tf, xf
        jump = np.abs(np.diff(xf0)) > rate * np.diff(tf0) + step
        out[fin[len(fin) - len(jump):]] = jump
        self._last[s] = (float(tf[-1]), float(xf[-1]))
        return out

    def _find_fills(self, t: np.ndarray, sig: dict[str, np.ndarray],
                    direction: np.ndarray) -> list[tuple[float, int]]:
        """The fills of a chunk: (t, the direction last moving) where the bucket is rolled
        back across ``fill_tilt`` with the boom low (lift below ``fill_lift``), armed
        again once the tilt is back below ``fill_tilt`` - 10 deg."""
        p = self.p
        tilt, lift = sig["tilt_angle"], sig["lift_angle"]
        mov = (sig["shaft_speed"] > self.profile.identifier.standstill_speed) \
            & (direction != 0) & np.isfinite(direction)
        idx = np.maximum.accumulate(np.where(mov, np.arange(len(t)), -1))
        last = np.where(idx >= 0, np.sign(direction[np.maximum(idx, 0)]), self._dir)
        moved = np.where(idx >= 0, t[np.maximum(idx, 0)], self._moved)
        # a fill counts only with the machine moving within FILL_MOVED s before it: with
        # the speed dead, the direction last moving is stale
        last = np.where(t - moved <= FILL_MOVED, last, 0)
        if mov.any():
            k = np.flatnonzero(mov)[-1]
            self._dir, self._moved = int(np.sign(direction[k])), float(t[k])
        with np.errstate(invalid="ignore"):
            up = tilt > p.fill_tilt
            down = tilt < p.fill_tilt - 10.0
        # the arming state at each sample: the last of up/down seen (carried across chunks)
        sel = np.flatnonzero(up | down)
        out: list[tuple[float, int]] = []
        if not len(sel):
            return out
        is_up = up[sel]
        prev = np.concatenate(([self._crowd], is_up[:-1]))
        self._crowd = bool(is_up[-1])
        with np.errstate(invalid="ignore"):
            hits = sel[is_up & ~prev & (lift[sel] < p.fill_lift)]
        return [(float(t[i]), int(last[i])) for i in hits]

    # -- the rules, window by window ---------------------------------------------------
    def _judge(self, w: _Win) -> None:
        p = self.p
        span = {s: (w.hi[s] - w.lo[s]) if w.hi[s] >= w.lo[s] else 0.0 for s in JUDGED}
        move = {"lift_angle": p.lift_move, "tilt_angle": p.tilt_move,
                "ls_pressure": p.pressure_move, "fuel_rate": p.fuel_move,
                "shaft_speed": p.speed_move}
        flagged = {s for (s, f) in self._open if f in ("flat", "range", "bounds")}
        # a signal vouches for another's work unless it does not measure (flat, range)
        # or jumped in this window (a spike's range is not motion)
        moving = {s for s in JUDGED if s not in flagged and not w.jumps.get(s) and (
            w.hi["shaft_speed"] > p.speed_move if s == "shaft_speed" else span[s] > move[s])}
        n_fuel = w.n - w.nan["fuel_rate"]
        mean = w.fuel_sum / n_fuel if n_fuel else math.nan
        if mean > p.fuel_work / 4 and "fuel_rate" not in flagged:
            self._idle = min(self._idle, mean)
        engine = mean > max(p.fuel_work, p.idle_factor * min(self._idle, p.idle_max)) \
            and "fuel_rate" not in flagged
        dt = p.window
        for s in JUDGED:
            others = len(moving - {s, "fuel_rate"})
            need = p.work_signals + (0 if engine or s == "fuel_rate" else 1)
            work = others >= need and (engine or s == "fuel_rate" or "fuel_rate" in flagged)
            self._span_rule(s, w, span[s], work, dt)
            self._out_rule(s, w)
            self._dropout_rule(s, w)
        for s in _SPIKED:
            self._spike_rule(s, w)
        self._gear_rule(w)
        self._sign_rule(w)

    def _span_rule(self, s: str, w: _Win, span: float, work: bool, dt: float) -> None:
        p = self.p
        key = _KEYS[s]
        need = getattr(p, f"{key}_span")
        tr = self._track[s]
        has = w.hi[s] >= w.lo[s]
        if has and (tr.hi - tr.lo if tr.hi >= tr.lo else 0.0) < need:
            lo, hi = min(tr.lo, w.lo[s]), max(tr.hi, w.hi[s])
        else:
            lo, hi = tr.lo, tr.hi
        if has and hi - lo >= need:
            # the signal spans what a healthy one does: whatever was open clears, and the
            # track starts again from this window
            for fault in ("flat", "range"):
                self._close(s, fault, w.t0)
            tr.lo, tr.hi, tr.work, tr.since = w.lo[s], w.hi[s], 0.0, math.nan
            tr.wlo, tr.whi = math.inf, -math.inf
            return
        tr.lo, tr.hi = lo, hi
        if not work:
            return
        if math.isnan(tr.since):
            tr.since = w.t0
        tr.work += dt
        if has and tr.work > dt:
            # the flat-or-range verdict leaves out the first window of work: the fault
            # may have begun inside it, a healthy part of it would make a stuck signal
            # look as if it moved
            tr.wlo, tr.whi = min(tr.wlo, w.lo[s]), max(tr.whi, w.hi[s])
        if tr.work >= p.work_time and not any((s, f) in self._open for f in ("flat", "range")):
            lo, hi = (tr.wlo, tr.whi) if tr.whi >= tr.wlo else (lo, hi)
            got = hi - lo if hi >= lo else 0.0
            unit = _UNITS[s]
            if got <= p.flat_share * need and (got == 0.0 or not _unit_hint(s, lo, hi)):
                detail = (f"flat: spans {got:.3g} {unit} over {tr.work:.0f} s of work "
                          f"(a healthy one spans {need:g}); reads {lo:.4g}"
                          + (" (dead: reads 0)" if abs(hi) < 1e-9 and abs(lo) < 1e-9 else ""))
                self._raise(s, "flat", tr.since, detail)
            else:
                hint = _unit_hint(s, lo, hi)
                detail = (f"range: spans only {lo:.4g} to {hi:.4g} {unit} over {tr.work:.0f} s "
                          f"of work (a healthy one spans {need:g})" + hint)
                self._raise(s, "range", tr.since, detail)

    def _out_rule(self, s: str, w: _Win) -> None:
        n = w.n - w.nan[s]
        if n and w.out[s] > OUT_SHARE * n:
            self._outrun[s] += 1
            if self._outrun[s] >= self.p.out_windows and (s, "bounds") not in self._open:
                unit = _UNITS[s]
                self._raise(s, "range", w.t0 - (self.p.out_windows - 1) * self.p.window,
                            f"range: reads {w.lo[s]:.4g} to {w.hi[s]:.4g} {unit}, outside "
                            f"the physical bounds in {self._outrun[s]} windows in a row"
                            + _unit_hint(s, w.lo[s], w.hi[s]), key="bounds")
        elif n:
            self._outrun[s] = 0

    def _dropout_rule(self, s: str, w: _Win) -> None:
        if not w.n:
            return
        q = self._drop[s]
        q.append((w.t0, w.nan[s], w.n))
        nan = sum(x[1] for x in q)
        tot = sum(x[2] for x in q)
        share = nan / tot
        if 2 * len(q) >= q.maxlen and share > self.p.dropout_share:  # type: ignore[operator]
            if (s, "dropout") not in self._open:
                first = next(x[0] for x in q if x[1] > self.p.dropout_share * x[2])
                self._raise(s, "dropout", first,
                            f"dropout: {share:.0%} of readings missing (NaN) over "
                            f"{w.t1 - q[0][0]:.0f} s")
        elif share <= self.p.dropout_share / 2:
            self._close(s, "dropout", w.t0)

    def _spike_rule(self, s: str, w: _Win) -> None:
        q = self._spk[s]
        q.append((w.t0, w.jumps[s]))
        n = sum(x[1] for x in q)
        if n >= self.p.spikes:
            if (s, "spike") not in self._open:
                first = next(x[0] for x in q if x[1])
                rate = {"lift_angle": self.p.lift_rate, "tilt_angle": self.p.tilt_rate,
                        "shaft_speed": self.p.speed_rate}[s]
                self._raise(s, "spike", first,
                            f"spike: {n} jumps faster than the sensor can move "
                            f"({rate:g} {_UNITS[s]}/s) within {w.t1 - first:.0f} s")
        elif n == 0:
            self._close(s, "spike", w.t0)

    def _gear_rule(self, w: _Win) -> None:
        if w.moving and 2 * w.fast > w.moving:
            self._gearrun += 1
            if self._gearrun >= self.p.out_windows and ("shaft_speed", "gear") not in self._open:
                self._raise("shaft_speed", "gear",
                            w.t0 - (self.p.out_windows - 1) * self.p.window,
                            f"gear: faster than the selected gear allows in {self._gearrun} "
                            f"windows (up to {w.hi['shaft_speed']:.3g} m/s; top speeds "
                            f"{', '.join(f'{x:g}' for x in self.p.gear_speed)} m/s): "
                            "metres_per_shaft_rad or the shaft speed's unit is wrong?")
        elif w.moving:
            self._gearrun = 0
            self._close("shaft_speed", "gear", w.t0)

    def _sign_rule(self, w: _Win) -> None:
        for f in w.fills:
            if f[1]:
                self._fills.append(f)
        q = self._fills
        if len(q) < (q.maxlen or 0):
            return
        rev = sum(1 for f in q if f[1] < 0) / len(q)
        if rev > self.p.reverse_share:
            if ("direction", "sign") not in self._open:
                self._raise("direction", "sign", next(f[0] for f in q if f[1] < 0),
                            f"sign: {rev:.0%} of the last {len(q)} fills made while "
                            "reversing (a loader fills driving into the pile): the "
                            "direction's sign is inverted?")
        elif rev < 0.5:
            self._close("direction", "sign", w.t0)

    # -- findings --------------------------------------------------------------------
    def _raise(self, signal: str, fault: str, start: float, detail: str,
               key: str | None = None) -> None:
        """A new finding; ``key``: the rule's own name where two rules raise one fault
        word (the span and the bounds rules both say ``range``)."""
        f = Finding(signal=signal, fault=fault, start=round(start, 3), end=None, detail=detail)
        self._open[(signal, key or fault)] = f
        self.findings.append(f)
        if len(self.findings) > MAX_FINDINGS:
            closed = next((i for i, g in enumerate(self.findings) if g.end is not None), 0)
            del self.findings[closed]
        self._new.append(f)
        log.warning("health: %s %s since t=%.1f s: %s", signal, fault, start, detail)

    def _close(self, signal: str, fault: str, t: float) -> None:
        f = self._open.pop((signal, fault), None)
        if f is not None:
            f.end = round(t, 3)
            log.info("health: %s %s cleared at t=%.1f s", signal, fault, t)


def _unit_hint(s: str, lo: float, hi: float) -> str:
    """A guess at the wrong unit from the values read."""
    top = max(abs(lo), abs(hi))
    if s in _ANGLES and top <= 1.7:
        return "; in radians, not degrees?"
    if s == "ls_pressure" and top <= 40.0:
        return "; in MPa, not bar?"
    if s == "ls_pressure" and top > 600.0:
        return "; in psi or kPa, not bar?"
    if s == "fuel_rate" and top <= 0.1:
        return "; in l/s, not l/h?"
    if s == "shaft_speed" and top > 15.0:
        return "; in rpm, not rad/s?"
    return ""
