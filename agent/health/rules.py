"""The health rules, judged window by window in time order (docs/health.md).

``Rules`` is the half of :class:`agent.health.Health` that decides: each closed window
goes through ``_judge``, which updates each rule's state and raises or clears findings.
"""

from __future__ import annotations

import logging
import math
from collections import deque

from agent.health.finding import (
    JUDGED,
    KEYS,
    OUT_SHARE,
    SPIKED,
    UNITS,
    Finding,
    Track,
    Win,
    unit_hint,
)
from shared.profile import HealthParams, MachineProfile

__all__ = ["MAX_FINDINGS", "Rules"]

log = logging.getLogger("agent.health")

#: the findings kept (``Health.findings``): beyond, the oldest closed one is dropped (it
#: was logged when raised), so a sensor flapping for weeks of ``run`` stays bounded
MAX_FINDINGS = 4096


class Rules:
    """The rules' state and verdicts (the stream's half is agent/health/monitor.py)."""

    profile: MachineProfile
    p: HealthParams
    findings: list[Finding]
    _open: dict[tuple[str, str], Finding]
    _track: dict[str, Track]
    _outrun: dict[str, int]
    _gearrun: int
    _spk: dict[str, deque[tuple[float, int]]]
    _drop: dict[str, deque[tuple[float, int, int]]]
    _drop_sum: dict[str, list[int]]
    _spk_sum: dict[str, int]
    _fills: deque[tuple[float, int]]
    _idle: float
    _new: list[Finding]

    def _judge(self, w: Win) -> None:
        p = self.p
        span = {s: (w.hi[s] - w.lo[s]) if w.hi[s] >= w.lo[s] else 0.0 for s in JUDGED}
        move = {"lift_angle": p.lift_move, "tilt_angle": p.tilt_move,
                "ls_pressure": p.pressure_move, "shaft_speed": p.speed_move}
        flagged = {s for (s, f) in self._open if f in ("flat", "range", "bounds")}
        # a signal vouches for another's work unless it does not measure (flat, range)
        # or jumped in this window (a spike's range is not motion)
        # (the fuel rate is the engine's evidence, below, not a moving signal's)
        moving = {s for s in move if s not in flagged and not w.jumps.get(s) and (
            w.hi["shaft_speed"] > p.speed_move if s == "shaft_speed" else span[s] > move[s])}
        n_fuel = w.n - w.nan["fuel_rate"]
        mean = w.fuel_sum / n_fuel if n_fuel else math.nan
        if mean > p.fuel_work / 4 and "fuel_rate" not in flagged:
            self._idle = min(self._idle, mean)
        engine = mean > max(p.fuel_work, p.idle_factor * min(self._idle, p.idle_max)) \
            and "fuel_rate" not in flagged
        dt = p.window
        for s in JUDGED:
            others = len(moving - {s})
            need = p.work_signals + (0 if engine or s == "fuel_rate" else 1)
            work = others >= need and (engine or s == "fuel_rate" or "fuel_rate" in flagged)
            self._span_rule(s, w, span[s], work, dt)
            self._out_rule(s, w)
            self._dropout_rule(s, w)
        for s in SPIKED:
            self._spike_rule(s, w)
        self._gear_rule(w)
        self._sign_rule(w)

    def _span_rule(self, s: str, w: Win, span: float, work: bool, dt: float) -> None:
        p = self.p
        key = KEYS[s]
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
            unit = UNITS[s]
            if got <= p.flat_share * need and (got == 0.0 or not unit_hint(s, lo, hi)):
                detail = (f"flat: spans {got:.3g} {unit} over {tr.work:.0f} s of work "
                          f"(a healthy one spans {need:g}); reads {lo:.4g}"
                          + (" (dead: reads 0)" if abs(hi) < 1e-9 and abs(lo) < 1e-9 else ""))
                self._raise(s, "flat", tr.since, detail)
            else:
                hint = unit_hint(s, lo, hi)
                detail = (f"range: spans only {lo:.4g} to {hi:.4g} {unit} over {tr.work:.0f} s "
                          f"of work (a healthy one spans {need:g})" + hint)
                self._raise(s, "range", tr.since, detail)

    def _out_rule(self, s: str, w: Win) -> None:
        n = w.n - w.nan[s]
        if n and w.out[s] > OUT_SHARE * n:
            self._outrun[s] += 1
            if self._outrun[s] >= self.p.out_windows and (s, "bounds") not in self._open:
                unit = UNITS[s]
                self._raise(s, "range", w.t0 - (self.p.out_windows - 1) * self.p.window,
                            f"range: reads {w.lo[s]:.4g} to {w.hi[s]:.4g} {unit}, outside "
                            f"the physical bounds in {self._outrun[s]} windows in a row"
                            + unit_hint(s, w.lo[s], w.hi[s]), key="bounds")
        elif n:
            self._outrun[s] = 0

    def _dropout_rule(self, s: str, w: Win) -> None:
        if not w.n:
            return
        q = self._drop[s]
        run = self._drop_sum[s]          # the NaN and all readings in q, kept as q moves
        if len(q) == q.maxlen:
            run[0] -= q[0][1]
            run[1] -= q[0][2]
        q.append((w.t0, w.nan[s], w.n))
        run[0] += w.nan[s]
        run[1] += w.n
        share = run[0] / run[1]
        if 2 * len(q) >= q.maxlen and share > self.p.dropout_share:  # type: ignore[operator]
            if (s, "dropout") not in self._open:
                first = next(x[0] for x in q if x[1] > self.p.dropout_share * x[2])
                self._raise(s, "dropout", first,
                            f"dropout: {share:.0%} of readings missing (NaN) over "
                            f"{w.t1 - q[0][0]:.0f} s")
        elif share <= self.p.dropout_share / 2:
            self._close(s, "dropout", w.t0)

    def _spike_rule(self, s: str, w: Win) -> None:
        q = self._spk[s]
        if len(q) == q.maxlen:
            self._spk_sum[s] -= q[0][1]
        q.append((w.t0, w.jumps[s]))
        self._spk_sum[s] += w.jumps[s]
        n = self._spk_sum[s]
        if n >= self.p.spikes:
            if (s, "spike") not in self._open:
                first = next(x[0] for x in q if x[1])
                rate = {"lift_angle": self.p.lift_rate, "tilt_angle": self.p.tilt_rate,
                        "shaft_speed": self.p.speed_rate}[s]
                self._raise(s, "spike", first,
                            f"spike: {n} jumps faster than the sensor can move "
                            f"({rate:g} {UNITS[s]}/s) within {w.t1 - first:.0f} s")
        elif n == 0:
            self._close(s, "spike", w.t0)

    def _gear_rule(self, w: Win) -> None:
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

    def _sign_rule(self, w: Win) -> None:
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


