"""The simulator's work cycles, scripted step by step on a Script: loading (short, long,
medium carry) and cleaning, each with the disturbances its flags add (scenario.FLAGS).

The steps draw from the script's random streams in a fixed order: a log is the same for
the same seed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from agent.simulate.script import Script

__all__ = ["loading", "cleaning"]


def loading(s: Script, long: bool, medium: bool = False) -> None:
    """A loading cycle: short (a V to a hauler), long (load & carry) or, ``medium``, a
    carry whose loaded distance r lies in ``medium_r`` (either side of psi)."""
    s.close_truth()
    start = s.now
    on = s.draw_flags("loading")
    _to_pile(s, long)
    t_fill, t_u_load = _fill(s, on)
    t_c, fill_end, load = t_u_load
    if "pile_toggle" in on:
        _pile_toggle(s)
    d2 = _away_from_pile(s, long, on)
    extra = _to_receiver(s, long, medium, on, d2)
    t_u = _dump(s, on)
    _reverse_away(s, long)
    kind = "long_loading" if long else "short_loading"
    if medium:   # by the true r against psi = 30 m (section 4.3.1), set in simulate()
        extra["medium"] = True
    s.record(kind, start, load=round(load, 3), t_fill=t_fill, t_dump=t_u, **extra)


def _to_pile(s: Script, long: bool) -> None:
    """1. Forward to the pile, lowering the boom and levelling the bucket."""
    op = s.op
    s.select(+1, 2 if long else 1)
    d1 = s.u(60, 220) if long else s.u(7, 14)
    vmax = op.speed * (s.u(3.5, 5.5) if long else s.u(2.2, 3.2))
    if op.hesitate > s.rng.random() and not long:
        h = s.u(1, 3)
        t0, t1 = s.drive(+1, h, 1.2, v_end=0.0)
        s.now += s.u(0.5, 2.0)
        _, t1 = s.drive(+1, max(d1 - h, 3), vmax, v_end=s.u(0.3, 0.6))
    else:
        t0, t1 = s.drive(+1, d1, vmax, v_end=s.u(0.3, 0.6))
    s.move("lift", max(t0 + 0.5, t1 - 6), t1 - 0.5, s.u(-38, -32))
    s.move("tilt", max(t0 + 0.5, t1 - 5), t1 - 0.8, s.u(-4, 4))
    if long:
        s.move("steer", t0 + 1, t0 + 1.5, 1.0)
        s.move("steer", t0 + 4, t0 + 4.5, 0.0)


def _fill(s: Script, on: set[str]) -> tuple[float, tuple[float, float, float]]:
    """2. Into the pile: creep while digging, lift and curl. (t_fill, (t_c: when the
    curl starts, fill_end, the load taken in t))."""
    op, mat = s.op, s.mat
    t_fill = s.now
    fill_t = s.u(1.8, 3.0) / op.speed
    creep = s.u(0.2, 0.5)
    v = s.tr["v"]
    v.key(t_fill + 0.4, creep)
    t_c = t_fill    # when the curl starts
    if mat.name == "shot_rock" and s.rng.random() < 0.6:
        # stuck against the rock face: the machine stalls, then breaks out by curling
        t_stop = t_fill + s.u(0.6, 1.2)
        v.key(t_stop, 0.0)
        t_c = t_stop + s.u(0.3, 0.8)
    else:
        v.key(t_fill + fill_t, creep * 0.5)
        v.key(t_fill + fill_t + s.u(0.2, 0.6), 0.0)
    s.move("dig", t_fill, t_fill + 0.5, mat.breakout)
    lift0 = s.tr["lift"].last
    tilt_end = s.u(38, 48)
    lift_end = lift0 + s.u(8, 18)
    shake = s.rng.random() < op.shake * mat.shake or "fill_shake" in on
    if shake:
        fill_end = _shaken_curl(s, t_c, fill_t, lift0, lift_end, tilt_end)
    else:
        s.move("tilt", t_c + 0.3, t_c + fill_t, tilt_end)
        s.move("lift", t_c + 0.2, t_c + fill_t, lift_end)
        fill_end = t_c + fill_t
    s.now = max(s.now, fill_end, v.t[-1])
    fill = float(np.clip(s.rng.normal(op.fill * mat.fill_factor, op.fill_sd), 0.45, 1.08))
    load = fill * s.spec.max_load
    s.move("load", t_c + 0.3, fill_end, load)
    s.move("dig", fill_end - 0.3, fill_end + 0.2, 0.0)
    s.now += s.u(0.1, 0.6)
    return t_fill, (t_c, fill_end, load)


def _shaken_curl(s: Script, t_c: float, fill_t: float, lift0: float, lift_end: float,
                 tilt_end: float) -> float:
    """A stepwise curl with the bucket shaken back and forth; when it ends."""
    n = int(s.rng.integers(3, 6))
    tt = t_c + 0.3
    step_t = fill_t * 1.6 / n
    tilt = s.tr["tilt"].last
    for i in range(n):
        up = (tilt_end - tilt) / (n - i) + s.u(6, 12)
        s.move("tilt", tt, tt + step_t * 0.55, tilt + up)
        s.move("lift", tt, tt + step_t * 0.55, lift0 + (lift_end - lift0) * (i + 1) / n)
        tilt = tilt + up - s.u(6, 12) if i < n - 1 else tilt + up
        s.move("tilt", tt + step_t * 0.55, tt + step_t, tilt)
        tt += step_t
    fill_end = tt
    s.now = max(s.now, fill_end)
    s.tr["v"].hold(fill_end)
    return fill_end


def _pile_toggle(s: Script) -> None:
    """Back a little and push in again (to top up the bucket)."""
    s.select(-1, 1, lead=s.fu(0.0, 0.4))
    s.drive(-1, s.fu(0.6, 1.8), 0.8)
    s.select(+1, 1, lead=s.fu(0.0, 0.4))
    s.drive(+1, s.fu(0.6, 1.8), 0.8)
    s.now += s.fu(0.1, 0.5)


def _away_from_pile(s: Script, long: bool, on: set[str]) -> float:
    """3. Away from the pile: reverse, or roll back on a slope with forward (or neutral)
    selected; the distance d2 backed out, m."""
    op = s.op
    d2 = s.u(4, 10) if long else s.u(6, 12)
    roll = s.rng.random() < s.slope_roll
    if "rollback" in on:
        roll = True
        if s.frng.random() < 0.5:
            s.select(0, 0, lead=s.fu(0.0, 0.4))   # neutral: rolls back freely
    if roll:
        t2, t3 = s.drive(-1, d2, s.u(1.0, 1.8) * op.speed, acc=0.6, dec=1.2)
    else:
        s.select(-1, 1)
        t2, t3 = s.drive(-1, d2, s.u(2.0, 3.0) * op.speed)
    carry = s.u(-12, -4) if long else s.u(-5, 5)
    s.move("lift", t2 + 0.3, t3, carry)
    s.move("steer", t2 + 0.5, t2 + 1.0, 1.0)
    s.move("steer", t3 - 1.0, t3 - 0.5, 0.0)
    return d2


def _to_receiver(s: Script, long: bool, medium: bool, on: set[str],
                 d2: float) -> dict[str, Any]:
    """4. Forward to the receiver (long: carry, maybe with a stop), lifting to dump
    height, and what happens there before the dump; the truth record's extras."""
    op = s.op
    s.now += s.u(0.1, 0.5)
    s.select(+1, 3 if long else 1)
    dump_lift = s.u(30, 45)
    early = s.fu(0.6, 1.6) if "early_tip" in on else 0.0   # boom still rising
    extra: dict[str, Any] = {}
    if long or medium:
        t4, extra = _carry(s, medium, on, d2, dump_lift, early)
    else:
        d3 = d2 * s.u(0.8, 1.2) + s.u(0, 3)
        t4, t5 = s.drive(+1, d3, s.u(2.0, 3.0) * op.speed)
        if "late_lift" not in on:
            s.move("lift", t4 + 0.2, t5 - 0.2 + early, dump_lift)
        s.move("steer", t4 + 0.5, t4 + 1.0, 1.0)
        s.move("steer", t5 - 1.5, t5 - 1.0, 0.0)
    s.move("tilt", t4 + 0.5, t4 + 1.5, s.u(40, 50))
    if "late_lift" in on:
        # standing at the hauler, the boom goes up to dump height only now
        tl = s.now + s.fu(0.2, 0.8)
        s.move("lift", tl, tl + s.fu(2.5, 4.5), dump_lift)
        s.wait(max(s.tr["lift"].t[-1] - s.now - early, 0.0))
    if "hauler_stop" in on:
        s.wait(s.fu(2.0, 25.0))     # waiting for the hauler to be ready
    if s.rng.random() < op.toggle:
        s.select(-1, 1)
        s.drive(-1, s.u(0.8, 2.0), 0.8)
        s.select(+1, 1)
        s.drive(+1, s.u(0.8, 2.0), 0.8)
    return extra


def _carry(s: Script, medium: bool, on: set[str], d2: float, dump_lift: float,
           early: float) -> tuple[float, dict[str, Any]]:
    """A long (or ``medium``) carry, maybe with a stop: (when the last leg starts, the
    truth record's extras: the stop's length)."""
    op = s.op
    extra: dict[str, Any] = {}
    d3 = s.u(60, 220)
    if medium:   # r = d3 - d2 (the creep into the pile is a few decimetres)
        d3 = d2 + s.fu(*s.medium_r)
    vmax = op.speed * s.u(4.0, 6.0)
    if s.rng.random() < s.stop_prob:
        part = d3 * s.u(0.3, 0.7)
        s.drive(+1, part, vmax)
        stop = s.u(7, 25)          # a stop longer than a dormant detection
        if s.stop_time != (7.0, 25.0):
            stop = s.fu(*s.stop_time)
        s.wait(stop)
        extra = {"stop": round(stop, 2)}
        t4, t5 = s.drive(+1, d3 - part, vmax)
    else:
        t4, t5 = s.drive(+1, d3, vmax)
    if "late_lift" not in on:
        s.move("lift", t5 - s.u(5, 7), t5 - 0.3 + early, dump_lift)
    return t4, extra


def _dump(s: Script, on: set[str]) -> float:
    """5. Dump, perhaps reversing already (b before u), perhaps shaking; the time of u."""
    op = s.op
    s.now += s.u(0.2, 0.8)
    dump_t = s.u(0.8, 1.6) / op.speed
    xi_frac = (s.tr["tilt"].last + 20) / (s.tr["tilt"].last + 50)
    t_dump0 = s.now
    t_u = t_dump0 + dump_t * xi_frac
    s.move("tilt", t_dump0, t_dump0 + dump_t, s.u(-58, -45))
    s.move("load", t_u - 0.1, t_dump0 + dump_t + 0.3, 0.0)
    bu = s.rng.random() < op.bu or "bu" in on
    if bu:
        s.now = t_u - s.u(0.3, 0.8)
        on.discard("xi_shake")
        return t_u
    s.now = t_dump0 + dump_t + s.u(0.2, 0.6)
    if s.rng.random() < op.dump_shake:
        for _ in range(int(s.rng.integers(2, 4))):
            s.move("tilt", s.now, s.now + 0.3, s.u(-40, -30))
            s.move("tilt", s.now + 0.3, s.now + 0.6, s.u(-58, -48))
            s.now += 0.6
    if "xi_shake" in on:
        # shaken back across xi (-20 deg), never near xi + the re-arm (-10 deg)
        for _ in range(int(s.frng.integers(2, 4))):
            s.move("tilt", s.now, s.now + 0.4, s.fu(-19.0, -15.0))
            s.move("tilt", s.now + 0.4, s.now + 0.8, s.fu(-58, -45))
            s.now += 0.8
    return t_u


def _reverse_away(s: Script, long: bool) -> None:
    """6. Reverse away, lowering the boom and levelling the bucket."""
    s.select(-1, 1)
    d4 = s.u(3, 8) if long else s.u(6, 12)
    t6, t7 = s.drive(-1, d4, s.u(2.0, 3.0) * s.op.speed)
    s.move("lift", max(t6 + 0.5, s.tr["lift"].t[-1]), t7 + 1.0, s.u(-30, -15))
    s.move("tilt", max(t6 + 0.8, s.tr["tilt"].t[-1]), t7, s.u(-5, 10))
    s.now = t7 + s.u(0.1, 0.5)


def cleaning(s: Script) -> None:
    """A cleaning cycle: push up onto a pile, tip the bucket out, reverse away."""
    op = s.op
    s.close_truth()
    start = s.now
    on = s.draw_flags("cleaning")
    s.select(+1, 1)
    d = s.u(5, 15)
    t0, t1 = s.drive(+1, d, s.u(1.5, 2.5) * op.speed, v_end=s.u(0.0, 0.3))
    s.move("lift", t0 + 0.3, t0 + 2.5, s.u(-38, -34))
    s.move("tilt", t0 + 0.3, t0 + 2.0, s.u(-4, 6))
    s.move("dig", t0 + 1, t0 + 2, 0.2)
    s.move("dig", t1 - 0.5, t1, 0.0)
    amount = s.spec.max_load * s.u(0.05, 0.25)
    s.move("load", t0 + 1, t1, amount)
    # push up onto the pile: lift a bit, perhaps curl, then tip it out
    tp = s.now
    s.move("lift", tp, tp + 1.2, s.u(-20, -5))
    if s.rng.random() < 0.5:
        s.move("tilt", tp, tp + 0.8, s.u(15, 30))
    s.now = tp + 1.3
    dump_t = s.u(0.8, 1.4)
    cur = s.tr["tilt"].last
    t_u = s.now + dump_t * (cur + 20) / (cur + 50)
    final = s.u(-55, -45)
    bu = s.rng.random() < op.bu or "bu" in on
    if "stepwise_dump" in on:
        # lowered, held (up to several seconds, while the material slides), lowered
        # again; perhaps back up a little in between, the boom too
        n = int(s.frng.integers(2, 5))
        t0 = s.now
        s.tr["v"].key(t0 + 0.5, 0.0)    # pressed against the pile, at rest
        for i in range(n):
            target = cur + (final - cur) * (i + 1) / n + (s.fu(-4, 4) if i < n - 1
                                                          else 0.0)
            step = s.fu(0.3, 0.9)
            s.move("tilt", s.now, s.now + step, target)
            s.now += step
            if i < n - 1:
                if s.frng.random() < 0.5:
                    back = s.fu(2.0, 15.0)
                    s.move("tilt", s.now, s.now + 0.5, target + back)
                    if s.frng.random() < 0.5:
                        s.move("lift", s.now, s.now + 0.5,
                                  s.tr["lift"].last + s.fu(1.0, 5.0))
                    s.now += 0.5
                s.now += s.fu(0.5, 7.0)    # held while the material slides
                s.tr["tilt"].hold(s.now)
        t_u = s.first_below("tilt", -20.0, t0)
        s.move("load", t_u, s.now, 0.0)
        s.now += s.u(0.2, 0.5)
        bu = False
        on.discard("bu")
    else:
        s.move("tilt", s.now, s.now + dump_t, final)
        s.move("load", t_u, s.now + dump_t, 0.0)
    if "stepwise_dump" in on:
        pass
    elif bu:
        s.now = t_u - s.u(0.3, 0.7)
    else:
        s.now += dump_t + s.u(0.2, 0.5)
    s.select(-1, 1)
    t2, t3 = s.drive(-1, s.u(5, 10), s.u(1.8, 2.6) * op.speed)
    s.move("lift", t2 + 0.5, t3, s.u(-35, -25))
    s.move("tilt", max(t2 + 0.8, s.tr["tilt"].t[-1]), t3, s.u(-3, 5))
    s.now = t3 + s.u(0.1, 0.5)
    s.record("cleaning", start, load=round(amount, 3))
