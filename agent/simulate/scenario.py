"""Operators, materials and missions: scripts of actuator keyframes with ground truth.

A mission is a sequence of activities (short or long loading, cleaning, dormant
waits, unspecified driving) performed by an operator style on a material.
Every activity appends keyframes to the actuator tracks and a truth record:
kind, [start, end] from its first motion to the next activity, true load and
true loaded distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.simulate.machine import FINE_HZ, MachineSpec

__all__ = ["OPERATORS", "MATERIALS", "MISSIONS", "FLAGS", "Operator", "Material", "Script",
           "build_mission"]


@dataclass(frozen=True)
class Operator:
    name: str
    speed: float        # pace factor
    fill: float         # mean fill factor
    fill_sd: float
    shake: float        # probability of shaking the bucket while filling (x material factor)
    toggle: float       # probability of an f/b repositioning toggle at the hauler
    bu: float           # probability of reversing before the dump completes (b before u)
    hesitate: float     # probability of a brief stop on the way (shorter than a dormant)
    dump_shake: float   # probability of shaking the bucket while dumping


OPERATORS = {
    "experienced": Operator("experienced", 1.10, 0.96, 0.04, 0.15, 0.05, 0.30, 0.05, 0.10),
    "intermediate": Operator("intermediate", 0.90, 0.90, 0.07, 0.30, 0.15, 0.40, 0.12, 0.20),
    "beginner": Operator("beginner", 0.70, 0.82, 0.10, 0.45, 0.30, 0.50, 0.25, 0.35),
}

#: A field calibration run: normal cycles, buckets deliberately filled from about half to
#: full so the weighed loads span the range (not one of the evaluation styles).
CALIBRATION = Operator("calibration", 0.90, 0.75, 0.20, 0.15, 0.05, 0.30, 0.05, 0.10)


def operator(name: str) -> Operator:
    """An operating style by name: one of OPERATORS, or "calibration"."""
    return CALIBRATION if name == "calibration" else OPERATORS[name]


@dataclass(frozen=True)
class Material:
    name: str
    shake: float       # multiplies the operator's shake probability
    breakout: float    # digging reaction 0-1 (pressure peaks at the pile)
    fill_factor: float


MATERIALS = {
    "gravel": Material("gravel", 0.5, 0.5, 1.0),
    "shot_rock": Material("shot_rock", 1.6, 1.0, 0.92),
}

MISSIONS = ("short", "long", "mixed", "rehandle", "medium", "cleanup")

#: Disturbances a scenario can add on top of its operator's habits, each drawn per cycle
#: with the scenario's ``flag_prob`` (from a stream of its own, so a scenario without
#: flags is simulated as before). A cycle's truth record lists those it got, so
#: ``evaluate`` reports recall per flag.
FLAGS = {
    # cleaning: the bucket emptied in several steps (tilt lowered, held, lowered again,
    # perhaps back up a little between steps) instead of one sweep
    "stepwise_dump": "cleaning",
    # the log starts with forward selected and the machine moves off within seconds
    "quick_start": "first",
    # loading on a slope: the loader rolls back out of the pile with forward or neutral
    # selected
    "rollback": "loading",
    # loading: a stop at the hauler before the dump (a few seconds to half a minute)
    "hauler_stop": "loading",
    # loading: a forward/backward toggle at the pile before backing out
    "pile_toggle": "loading",
    # loading: the bucket shaken while filling
    "fill_shake": "loading",
    # loading and cleaning: reversing before the dump completes (b before u)
    "bu": "any",
    # loading: the boom lifted to dump height only at the hauler, standing
    "late_lift": "loading",
    # loading: tipping while the boom still rises
    "early_tip": "loading",
    # loading: the bucket shaken while dumping, its tilt back across xi (never far
    # enough above it to re-arm rule 5)
    "xi_shake": "loading",
}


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
        op, mat, spec = self.op, self.mat, self.spec
        self.close_truth()
        start = self.now
        on = self.draw_flags("loading")
        # 1. forward to the pile, lowering the boom and levelling the bucket
        self.select(+1, 2 if long else 1)
        d1 = self.u(60, 220) if long else self.u(7, 14)
        vmax = op.speed * (self.u(3.5, 5.5) if long else self.u(2.2, 3.2))
        if op.hesitate > self.rng.random() and not long:
            h = self.u(1, 3)
            t0, t1 = self.drive(+1, h, 1.2, v_end=0.0)
            self.now += self.u(0.5, 2.0)
            t0b, t1 = self.drive(+1, max(d1 - h, 3), vmax, v_end=self.u(0.3, 0.6))
        else:
            t0, t1 = self.drive(+1, d1, vmax, v_end=self.u(0.3, 0.6))
        self.move("lift", max(t0 + 0.5, t1 - 6), t1 - 0.5, self.u(-38, -32))
        self.move("tilt", max(t0 + 0.5, t1 - 5), t1 - 0.8, self.u(-4, 4))
        if long:
            self.move("steer", t0 + 1, t0 + 1.5, 1.0)
            self.move("steer", t0 + 4, t0 + 4.5, 0.0)
        # 2. into the pile: creep while digging, lift and curl
        t_fill = self.now
        fill_t = self.u(1.8, 3.0) / op.speed
        creep = self.u(0.2, 0.5)
        v = self.tr["v"]
        v.key(t_fill + 0.4, creep)
        t_c = t_fill    # when the curl starts
        if mat.name == "shot_rock" and self.rng.random() < 0.6:
            # stuck against the rock face: the machine stalls, then breaks out by curling
            t_stop = t_fill + self.u(0.6, 1.2)
            v.key(t_stop, 0.0)
            t_c = t_stop + self.u(0.3, 0.8)
        else:
            v.key(t_fill + fill_t, creep * 0.5)
            v.key(t_fill + fill_t + self.u(0.2, 0.6), 0.0)
        self.move("dig", t_fill, t_fill + 0.5, mat.breakout)
        lift0 = self.tr["lift"].last
        tilt_end = self.u(38, 48)
        lift_end = lift0 + self.u(8, 18)
        shake = self.rng.random() < op.shake * mat.shake or "fill_shake" in on
        if shake:
            # stepwise curl with the bucket shaken back and forth
            n = int(self.rng.integers(3, 6))
            tt = t_c + 0.3
            step_t = fill_t * 1.6 / n
            tilt = self.tr["tilt"].last
            for i in range(n):
                up = (tilt_end - tilt) / (n - i) + self.u(6, 12)
                self.move("tilt", tt, tt + step_t * 0.55, tilt + up)
                self.move("lift", tt, tt + step_t * 0.55, lift0 + (lift_end - lift0) * (i + 1) / n)
                tilt = tilt + up - self.u(6, 12) if i < n - 1 else tilt + up
                self.move("tilt", tt + step_t * 0.55, tt + step_t, tilt)
                tt += step_t
            fill_end = tt
            self.now = max(self.now, fill_end)
            v.hold(fill_end)
        else:
            self.move("tilt", t_c + 0.3, t_c + fill_t, tilt_end)
            self.move("lift", t_c + 0.2, t_c + fill_t, lift_end)
            fill_end = t_c + fill_t
        self.now = max(self.now, fill_end, v.t[-1])
        fill = float(np.clip(self.rng.normal(op.fill * mat.fill_factor, op.fill_sd), 0.45, 1.08))
        load = fill * spec.max_load
        self.move("load", t_c + 0.3, fill_end, load)
        self.move("dig", fill_end - 0.3, fill_end + 0.2, 0.0)
        self.now += self.u(0.1, 0.6)
        if "pile_toggle" in on:
            # back a little and push in again (to top up the bucket)
            self.select(-1, 1, lead=self.fu(0.0, 0.4))
            self.drive(-1, self.fu(0.6, 1.8), 0.8)
            self.select(+1, 1, lead=self.fu(0.0, 0.4))
            self.drive(+1, self.fu(0.6, 1.8), 0.8)
            self.now += self.fu(0.1, 0.5)
        # 3. away from the pile: reverse, or roll back on a slope with forward (or neutral)
        # selected
        d2 = self.u(4, 10) if long else self.u(6, 12)
        roll = self.rng.random() < self.slope_roll
        if "rollback" in on:
            roll = True
            if self.frng.random() < 0.5:
                self.select(0, 0, lead=self.fu(0.0, 0.4))   # neutral: rolls back freely
        if roll:
            t2, t3 = self.drive(-1, d2, self.u(1.0, 1.8) * op.speed, acc=0.6, dec=1.2)
        else:
            self.select(-1, 1)
            t2, t3 = self.drive(-1, d2, self.u(2.0, 3.0) * op.speed)
        carry = self.u(-12, -4) if long else self.u(-5, 5)
        self.move("lift", t2 + 0.3, t3, carry)
        self.move("steer", t2 + 0.5, t2 + 1.0, 1.0)
        self.move("steer", t3 - 1.0, t3 - 0.5, 0.0)
        # 4. forward to the receiver (long: carry, maybe with a stop), lifting to dump height
        self.now += self.u(0.1, 0.5)
        self.select(+1, 3 if long else 1)
        dump_lift = self.u(30, 45)
        early = self.fu(0.6, 1.6) if "early_tip" in on else 0.0   # boom still rising
        if long or medium:
            d3 = self.u(60, 220)
            if medium:   # r = d3 - d2 (the creep into the pile is a few decimetres)
                d3 = d2 + self.fu(*self.medium_r)
            vmax = op.speed * self.u(4.0, 6.0)
            if self.rng.random() < self.stop_prob:
                part = d3 * self.u(0.3, 0.7)
                self.drive(+1, part, vmax)
                stop = self.u(7, 25)          # a stop longer than a dormant detection
                if self.stop_time != (7.0, 25.0):
                    stop = self.fu(*self.stop_time)
                self.wait(stop)
                self.truth_extra = {"stop": round(stop, 2)}
                t4, t5 = self.drive(+1, d3 - part, vmax)
            else:
                t4, t5 = self.drive(+1, d3, vmax)
            if "late_lift" not in on:
                self.move("lift", t5 - self.u(5, 7), t5 - 0.3 + early, dump_lift)
        else:
            d3 = d2 * self.u(0.8, 1.2) + self.u(0, 3)
            t4, t5 = self.drive(+1, d3, self.u(2.0, 3.0) * op.speed)
            if "late_lift" not in on:
                self.move("lift", t4 + 0.2, t5 - 0.2 + early, dump_lift)
            self.move("steer", t4 + 0.5, t4 + 1.0, 1.0)
            self.move("steer", t5 - 1.5, t5 - 1.0, 0.0)
        self.move("tilt", t4 + 0.5, t4 + 1.5, self.u(40, 50))
        if "late_lift" in on:
            # standing at the hauler, the boom goes up to dump height only now
            tl = self.now + self.fu(0.2, 0.8)
            self.move("lift", tl, tl + self.fu(2.5, 4.5), dump_lift)
            self.wait(max(self.tr["lift"].t[-1] - self.now - early, 0.0))
        if "hauler_stop" in on:
            self.wait(self.fu(2.0, 25.0))     # waiting for the hauler to be ready
        if self.rng.random() < op.toggle:
            self.select(-1, 1)
            self.drive(-1, self.u(0.8, 2.0), 0.8)
            self.select(+1, 1)
            self.drive(+1, self.u(0.8, 2.0), 0.8)
        # 5. dump, perhaps reversing already (b before u), perhaps shaking
        self.now += self.u(0.2, 0.8)
        dump_t = self.u(0.8, 1.6) / op.speed
        xi_frac = (self.tr["tilt"].last + 20) / (self.tr["tilt"].last + 50)
        t_dump0 = self.now
        t_u = t_dump0 + dump_t * xi_frac
        self.move("tilt", t_dump0, t_dump0 + dump_t, self.u(-58, -45))
        self.move("load", t_u - 0.1, t_dump0 + dump_t + 0.3, 0.0)
        bu = self.rng.random() < op.bu or "bu" in on
        if bu:
            self.now = t_u - self.u(0.3, 0.8)
            on.discard("xi_shake")
        else:
            self.now = t_dump0 + dump_t + self.u(0.2, 0.6)
            if self.rng.random() < op.dump_shake:
                for _ in range(int(self.rng.integers(2, 4))):
                    self.move("tilt", self.now, self.now + 0.3, self.u(-40, -30))
                    self.move("tilt", self.now + 0.3, self.now + 0.6, self.u(-58, -48))
                    self.now += 0.6
            if "xi_shake" in on:
                # shaken back across xi (-20 deg), never near xi + the re-arm (-10 deg)
                for _ in range(int(self.frng.integers(2, 4))):
                    self.move("tilt", self.now, self.now + 0.4, self.fu(-19.0, -15.0))
                    self.move("tilt", self.now + 0.4, self.now + 0.8, self.fu(-58, -45))
                    self.now += 0.8
        # 6. reverse away, lowering the boom and levelling the bucket
        self.select(-1, 1)
        d4 = self.u(3, 8) if long else self.u(6, 12)
        t6, t7 = self.drive(-1, d4, self.u(2.0, 3.0) * op.speed)
        self.move("lift", max(t6 + 0.5, self.tr["lift"].t[-1]), t7 + 1.0, self.u(-30, -15))
        self.move("tilt", max(t6 + 0.8, self.tr["tilt"].t[-1]), t7, self.u(-5, 10))
        self.now = t7 + self.u(0.1, 0.5)
        extra, self.truth_extra = getattr(self, "truth_extra", {}), {}
        kind = "long_loading" if long else "short_loading"
        if medium:   # by the true r against psi = 30 m (section 4.3.1), set in simulate()
            extra["medium"] = True
        self.record(kind, start, load=round(load, 3), t_fill=t_fill, t_dump=t_u, **extra)

    def cleaning(self) -> None:
        op = self.op
        self.close_truth()
        start = self.now
        on = self.draw_flags("cleaning")
        self.select(+1, 1)
        d = self.u(5, 15)
        t0, t1 = self.drive(+1, d, self.u(1.5, 2.5) * op.speed, v_end=self.u(0.0, 0.3))
        self.move("lift", t0 + 0.3, t0 + 2.5, self.u(-38, -34))
        self.move("tilt", t0 + 0.3, t0 + 2.0, self.u(-4, 6))
        self.move("dig", t0 + 1, t0 + 2, 0.2)
        self.move("dig", t1 - 0.5, t1, 0.0)
        amount = self.spec.max_load * self.u(0.05, 0.25)
        self.move("load", t0 + 1, t1, amount)
        # push up onto the pile: lift a bit, perhaps curl, then tip it out
        tp = self.now
        self.move("lift", tp, tp + 1.2, self.u(-20, -5))
        if self.rng.random() < 0.5:
            self.move("tilt", tp, tp + 0.8, self.u(15, 30))
        self.now = tp + 1.3
        dump_t = self.u(0.8, 1.4)
        cur = self.tr["tilt"].last
        t_u = self.now + dump_t * (cur + 20) / (cur + 50)
        final = self.u(-55, -45)
        bu = self.rng.random() < op.bu or "bu" in on
        if "stepwise_dump" in on:
            # lowered, held (up to several seconds, while the material slides), lowered
            # again; perhaps back up a little in between, the boom too
            n = int(self.frng.integers(2, 5))
            t0 = self.now
            self.tr["v"].key(t0 + 0.5, 0.0)    # pressed against the pile, at rest
            for i in range(n):
                target = cur + (final - cur) * (i + 1) / n + (self.fu(-4, 4) if i < n - 1
                                                              else 0.0)
                step = self.fu(0.3, 0.9)
                self.move("tilt", self.now, self.now + step, target)
                self.now += step
                if i < n - 1:
                    if self.frng.random() < 0.5:
                        back = self.fu(2.0, 15.0)
                        self.move("tilt", self.now, self.now + 0.5, target + back)
                        if self.frng.random() < 0.5:
                            self.move("lift", self.now, self.now + 0.5,
                                      self.tr["lift"].last + self.fu(1.0, 5.0))
                        self.now += 0.5
                    self.now += self.fu(0.5, 7.0)    # held while the material slides
                    self.tr["tilt"].hold(self.now)
            t_u = self.first_below("tilt", -20.0, t0)
            self.move("load", t_u, self.now, 0.0)
            self.now += self.u(0.2, 0.5)
            bu = False
            on.discard("bu")
        else:
            self.move("tilt", self.now, self.now + dump_t, final)
            self.move("load", t_u, self.now + dump_t, 0.0)
        if "stepwise_dump" in on:
            pass
        elif bu:
            self.now = t_u - self.u(0.3, 0.7)
        else:
            self.now += dump_t + self.u(0.2, 0.5)
        self.select(-1, 1)
        t2, t3 = self.drive(-1, self.u(5, 10), self.u(1.8, 2.6) * op.speed)
        self.move("lift", t2 + 0.5, t3, self.u(-35, -25))
        self.move("tilt", max(t2 + 0.8, self.tr["tilt"].t[-1]), t3, self.u(-3, 5))
        self.now = t3 + self.u(0.1, 0.5)
        self.record("cleaning", start, load=round(amount, 3))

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


def build_mission(script: Script, mission: str, duration: float) -> None:
    """Fill ``script`` with a mission of about ``duration`` seconds."""
    rng = script.rng
    if mission not in MISSIONS:
        raise ValueError(f"unknown mission {mission!r}; expected one of {', '.join(MISSIONS)}")
    if rng.random() < 0.5 and "quick_start" not in script.flags:
        script.dormant(script.u(15, 40))
    if "quick_start" in script.flags and script.frng.random() < 0.5:
        script.cleaning()     # the first cycle of the log a cleaning
    while script.now < duration:
        if mission == "rehandle":
            # re-handling at a stockpile: a few buckets, then long waits for the next truck
            for _ in range(int(rng.integers(2, 4))):
                script.loading(long=False)
            script.dormant(script.u(90, 300))
            continue
        if mission == "cleanup":
            # a truck, then the site cleaned of what was dropped
            for _ in range(int(rng.integers(2, 4))):
                script.loading(long=False)
            for _ in range(int(rng.integers(2, 6))):
                script.cleaning()
            if rng.random() < 0.3:
                script.dormant(script.u(15, 60))
            continue
        if mission == "medium":
            # carries of 22-38 m loaded distance: r on both sides of psi
            for _ in range(int(rng.integers(2, 5))):
                script.loading(long=False, medium=True)
            pause = rng.random()
        elif mission == "short" or (mission == "mixed" and rng.random() < 0.5):
            for _ in range(int(rng.integers(3, 7))):     # one truck
                script.loading(long=False)
            pause = rng.random()
        else:
            for _ in range(int(rng.integers(2, 5))):
                script.loading(long=True)
            pause = rng.random()
        # truck change: clean the site, wait, or drive about
        if pause < 0.35:
            for _ in range(int(rng.integers(1, 4))):
                script.cleaning()
        elif pause < 0.7:
            script.dormant(script.u(20, 120))
        elif pause < 0.85:
            script.unspecified()
        else:
            script.cleaning()
            script.dormant(script.u(15, 60))
    script.finish()
