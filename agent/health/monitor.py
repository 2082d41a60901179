"""The health checks' stream: chunks of samples reduced to windows, in bounded memory.

Each chunk is cut at the windows' edges (``[health] window`` s, aligned on t) and
reduced with numpy to a few numbers per signal and window; a window is judged
(agent/health/rules.py) once a sample beyond it arrives, or at ``flush``. The carries
across chunks (the last finite reading of each spiked signal, the direction last
moving, the fill detector's arming) make any chunking give the same findings.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from agent.health.finding import FILL_MOVED, JUDGED, SPIKED, Finding, Track, Win
from agent.health.rules import Rules
from shared.profile import HealthParams, MachineProfile
from shared.signals import Samples

__all__ = ["Health", "PENDING_MAX"]

#: samples gathered at most before they are reduced, whatever their span
PENDING_MAX = 1 << 16


class Health(Rules):
    """The health rules over one stream of samples (see the module docstring)."""

    def __init__(self, profile: MachineProfile) -> None:
        self.profile = profile
        self.p: HealthParams = profile.health
        self.findings: list[Finding] = []
        self._open: dict[tuple[str, str], Finding] = {}
        self._win: Win | None = None
        self._track = {s: Track() for s in JUDGED}
        self._outrun = dict.fromkeys(JUDGED, 0)
        self._gearrun = 0
        n_spk = max(1, math.ceil(self.p.spike_time / self.p.window))
        n_drop = max(1, math.ceil(self.p.dropout_time / self.p.window))
        self._spk: dict[str, deque[tuple[float, int]]] = {
            s: deque(maxlen=n_spk) for s in SPIKED}
        self._drop: dict[str, deque[tuple[float, int, int]]] = {
            s: deque(maxlen=n_drop) for s in JUDGED}
        self._fills: deque[tuple[float, int]] = deque(maxlen=self.p.fills)
        self._drop_sum = {s: [0, 0] for s in JUDGED}
        self._spk_sum = dict.fromkeys(SPIKED, 0)
        # sample-to-sample carry: the last finite reading of each spiked signal, the
        # direction last moving, the tilt a fill's rate is taken from
        self._last: dict[str, tuple[float, float]] = {}
        self._dir = 0
        self._moved = -math.inf
        self._idle = math.inf      # l/h: the lowest window mean of the engine running
        self._crowd = True     # the tilt was last above fill_tilt: not armed
        self._new: list[Finding] = []
        # chunks gathered until they span a window (the rules' cost is per reduction,
        # not per sample: 1-s chunks of a live stream would pay it fifty times a window)
        self._pending: list[Samples] = []
        self._pending_n = 0

    def reset(self) -> None:
        self.__init__(self.profile)  # type: ignore[misc]

    # -- streaming -------------------------------------------------------------------
    def update(self, chunk: Samples) -> list[Finding]:
        """Take ``chunk``; the findings raised meanwhile. Chunks are reduced together
        once they span a window (or PENDING_MAX samples): the same findings whatever the
        chunking, raised at most a window later; ``drain``, ``suspect`` and ``flush``
        reduce what is pending first."""
        if len(chunk):
            self._pending.append(chunk)
            self._pending_n += len(chunk)
            span = float(chunk.t[-1]) - float(self._pending[0].t[0])
            if span >= self.p.window or self._pending_n >= PENDING_MAX:
                self.drain()
        out, self._new = self._new, []
        return out

    def drain(self) -> None:
        """Reduce the chunks pending."""
        if not self._pending:
            return
        parts, self._pending, self._pending_n = self._pending, [], 0
        self._reduce(parts[0] if len(parts) == 1 else Samples.concat(parts))

    def flush(self) -> list[Finding]:
        self.drain()
        if self._win is not None:
            self._judge(self._win)
            self._win = None
        out, self._new = self._new, []
        return out

    def suspect(self, t0: float, t1: float) -> list[str]:
        """The signals with a finding overlapping [t0, t1], sorted."""
        self.drain()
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
        for s in SPIKED:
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
            w = self._win if self._win is not None else Win(kk)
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
