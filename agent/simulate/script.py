"""The simulator's script: actuator keyframe tracks plus ground truth, built activity by
activity.

Every activity appends keyframes to the actuator tracks and a truth record: kind,
[start, end] from its first motion to the next activity, true load and true loaded
distance. The primitives (select a gear, drive, wait, move an actuator) and the simple
activities are here; the loading and cleaning cycles in activities.py.
"""

from __future__ import annotations

import numpy as np

from agent.simulate import activities
from agent.simulate.machine import FINE_HZ, MachineSpec
from agent.simulate.scenario import FLAGS, Material, Operator

__all__ = ["Script"]


class _Track:
    __slots__ = ("t", "v")

    def __init__(self, v0: float) -> None:
        self.t = [0.0]
        self.v = [float(v0)]

    def key(self, t: float, v: float) -> None:
        t = max(t, self.t[-1])
        self.t.append(t)
        self.v.append(float(v))

    def hold(self, t: float) -> None:
        self.key(t, self.v[-1])

    def ramp(self, t0: float, t1: float, v: float) -> None:
        self.hold(t0)
        self.key(max(t1, t0), v)

    def step(self, t: float, v: float) -> None:
        self.hold(t)
        self.key(t, v)

    @property
    def last(self) -> float:
        return self.v[-1]


class Script:
    """Keyframe tracks plus truth, built activity by activity."""

    LINEAR = ("v", "lift", "tilt", "steer", "dig", "load")
    STEPS = ("direction", "gear")

    def __init__(self, spec: MachineSpec, op: Operator, mat: Material, rng: np.random.Generator,
                 slope_roll: float = 0.0, stop_prob: float = 0.0,
                 flags: tuple[str, ...] = (), flag_prob: float = 0.5,
                 flag_rng: np.random.Generator | None = None,
                 stop_time: tuple[float, float] = (7.0, 25.0),
                 medium_r: tuple[float, float] = (22.0, 38.0)) -> None:
        self.spec, self.op, self.mat, self.rng = spec, op, mat, rng
        self.slope_roll = slope_roll
        self.stop_prob = stop_prob
        unknown = set(flags) - set(FLAGS)
        if unknown:
            raise ValueError(f"unknown flag(s) {', '.join(sorted(unknown))}; expected some of "
                             f"{', '.join(FLAGS)}")
        self.flags = tuple(flags)
        self.flag_prob = flag_prob
        self.frng = flag_rng if flag_rng is not None else np.random.default_rng(0)
        self.stop_time = stop_time
        self.medium_r = medium_r
        quick = "quick_start" in self.flags
        self.tr = {n: _Track(v) for n, v in (("v", 0), ("lift", -35), ("tilt", 0), ("steer", 0),
                                               ("dig", 0), ("load", 0),
                                               ("direction", 1 if quick else -1),
                                               ("gear", 1))}
        self.now = float(self.frng.uniform(0.3, 3.0)) if quick else 2.0
        self.truth: list[dict] = []
        self._on: set[str] = {"quick_start"} if quick else set()   # flags of this cycle

    def draw_flags(self, kind: str) -> set[str]:
        """The flags this cycle gets (each with ``flag_prob``), plus quick_start on the
        first cycle of a quick-start log."""
        on = {f for f in self._on if f == "quick_start" and not self.truth}
        for f in self.flags:
            if FLAGS[f] in (kind, "any") and self.frng.random() < self.flag_prob:
                on.add(f)
        self._on = on
        return on

    def fu(self, a: float, b: float) -> float:
        """A draw for a flag's disturbance (the flags' own stream)."""
        return float(self.frng.uniform(a, b))

    # -- primitives ------------------------------------------------------------------------
    def u(self, a: float, b: float) -> float:
        return float(self.rng.uniform(a, b))

    def select(self, direction: int, gear: int, lead: float | None = None) -> None:
        lead = self.u(0.0, 0.4) if lead is None else lead
        t = max(self.now - lead, self.tr["direction"].t[-1])
        if self.tr["direction"].last != direction:
            self.tr["direction"].step(t, direction)
        if self.tr["gear"].last != gear:
            self.tr["gear"].step(t, gear)

    def drive(self, sign: int, dist: float, vmax: float, acc: float = 1.0, dec: float = 1.4,
              v_end: float = 0.0) -> tuple[float, float]:
        """True motion of ``sign`` over ``dist`` m, trapezoidal speed; returns (t0, t1)."""
        vmax = max(vmax, 0.3)
        d_acc = vmax**2 / (2 * acc)
        d_dec = (vmax**2 - v_end**2) / (2 * dec)
        if d_acc + d_dec > dist:
            vmax = max(np.sqrt(max(2 * dist * acc * dec / (acc + dec), 0.09)), v_end + 0.1)
            d_acc = vmax**2 / (2 * acc)
            d_dec = max((vmax**2 - v_end**2) / (2 * dec), 0.0)
        cruise = max(dist - d_acc - d_dec, 0.0) / vmax
        t0 = self.now
        v = self.tr["v"]
        v.hold(t0)
        ta = t0 + vmax / acc
        tc = ta + cruise
        td = tc + (vmax - v_end) / dec
        v.key(ta, sign * vmax)
        v.key(tc, sign * vmax)
        v.key(td, sign * v_end)
        self.now = td
        return t0, td

    def wait(self, dur: float) -> None:
        """Stand still (v is 0 at the end of every drive)."""
        self.tr["v"].hold(self.now)
        self.now += dur
        self.tr["v"].hold(self.now)

    def move(self, name: str, t0: float, t1: float, target: float) -> None:
        self.tr[name].ramp(t0, t1, target)

    def record(self, kind: str, start: float, **extra) -> None:
        rec = {"kind": kind, "start": start, "end": None, **extra}
        if self._on:
            rec["flags"] = sorted(self._on)
        self._on = set()
        self.truth.append(rec)

    def close_truth(self) -> None:
        if self.truth and self.truth[-1]["end"] is None:
            self.truth[-1]["end"] = self.now

    # -- activities ------------------------------------------------------------------------
    def first_below(self, name: str, level: float, after: float) -> float:
        """The first time after ``after`` that track ``name`` falls below ``level``."""
        tr = self.tr[name]
        for i in range(1, len(tr.t)):
            t0, t1, v0, v1 = tr.t[i - 1], tr.t[i], tr.v[i - 1], tr.v[i]
            if t1 < after or v1 >= level:
                continue
            if v0 < level:
                return max(t0, after)
            return t0 + (t1 - t0) * (v0 - level) / (v0 - v1)
        return tr.t[-1]

    def loading(self, long: bool, medium: bool = False) -> None:
        """A loading cycle: short (a V to a hauler), long (load & carry) or, ``medium``, a
        carry whose loaded distance r lies in ``medium_r`` (either side of psi)."""
        activities.loading(self, long, medium)

    def cleaning(self) -> None:
        """A cleaning cycle: push up onto a pile and tip the bucket out."""
        activities.cleaning(self)

    def dormant(self, dur: float) -> None:
        self.close_truth()
        start = self.now
        for n in self.tr.values():
            n.hold(start)
        self.now += dur
        self.record("dormant" if dur >= 12 else "unspecified", start)

    def unspecified(self) -> None:
        """Driving about with no work cycle: travel, turns, boom adjustments, no dump."""
        self.close_truth()
        start = self.now
        for _ in range(int(self.rng.integers(1, 4))):
            self.select(+1, 2)
            t0, t1 = self.drive(+1, self.u(15, 80), self.u(3, 6))
            self.move("steer", t0 + 1, t0 + 1.5, 1.0)
            self.move("steer", t1 - 2, t1 - 1.5, 0.0)
            self.move("lift", t0 + 1, t0 + 3, self.u(-25, 0))
            self.move("tilt", t0 + 1, t0 + 2, self.u(15, 45))
            if self.rng.random() < 0.4:
                self.now += self.u(0.5, 3.0)   # short stop, below a dormant
            self.select(-1, 1)
            t2, t3 = self.drive(-1, self.u(4, 15), self.u(1.5, 3))
            self.move("steer", t2 + 0.5, t2 + 1, 1.0)
            self.move("steer", t3 - 1, t3 - 0.5, 0.0)
            self.move("lift", t2 + 0.5, t3, self.u(-36, -20))
            self.now = t3 + self.u(0.2, 1.0)
        self.move("tilt", self.now - 1.5, self.now - 0.5, self.u(-3, 6))
        self.record("unspecified", start)

    def finish(self) -> None:
        self.close_truth()
        for n in self.tr.values():
            n.hold(self.now + 3.0)
        self.now += 3.0

    # -- output ----------------------------------------------------------------------------
    def tracks(self) -> dict[str, np.ndarray]:
        n = int(self.now * FINE_HZ) + 1
        grid = np.arange(n) / FINE_HZ
        out = {}
        for name, tr in self.tr.items():
            kt, kv = np.asarray(tr.t), np.asarray(tr.v)
            if name in self.STEPS:
                i = np.searchsorted(kt, grid, side="right") - 1
                out[name] = kv[np.clip(i, 0, len(kv) - 1)]
            else:
                out[name] = np.interp(grid, kt, kv)
        return out
