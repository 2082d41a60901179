"""Every rule and threshold pinned by its specification (the paper's rules 1-6, figures 6-8,
equations 7-12 and the extensions the README states), on hand-built signals and event
words with values on both sides of each threshold, through every implementation in use
(the compiled cores and the Python references; LOADER_PUREPYTHON=1 runs the references
alone). None of these compares one path with the other: each states what the rule says.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agent.cycles import matcher as matcher_mod
from agent.cycles.matcher import Matcher
from agent.cycles.patterns import default_patterns
from agent.estimates import load
from agent.estimates.distance import loaded_distance, split_kind
from agent.estimates.load import (
    STANDBY_QUANTILE,
    LoadEstimator,
    estimate_pressure,
    standby_pressure,
)
from agent.events import fast
from agent.events.detector import Event
from agent.events.frontend import make_frontend
from agent.identifier import identify
from agent.simulate.generate import Scenario, simulate
from shared.profile import IdentifierParams, LoadModel
from tests.conftest import build, profile_of, samples_of

K = 0.05   # metres per shaft radian
DETECTORS = [False] + ([True] if fast.available() else [])
MATCHERS = [False] + ([True] if matcher_mod.available() else [])
LOADS = [False] + ([True] if load.available() else [])
P = IdentifierParams()


def pw(t, points):
    xs, ys = zip(*points, strict=True)
    return np.interp(t, xs, ys)


def detect(s, compiled, **over):
    fe = make_frontend(IdentifierParams(**over), K, compiled)
    _, ev = fe.update(s)
    return ev + fe.flush()


def word(events, optional=False, only="abdflu"):
    return "".join(e.letters for e in events
                   if (optional or not e.optional) and e.letters in only)


def moving(t, points, direction=None):
    """Signed speed points (m/s) -> (shaft, direction); direction given or the sign of v
    held through standstills (forward before the first motion)."""
    v = pw(t, points)
    if direction is None:
        sg = np.sign(v)
        idx = np.maximum.accumulate(np.where(sg != 0, np.arange(len(v)), 0))
        direction = sg[idx]
        direction[direction == 0] = 1.0
    return np.abs(v) / K, np.asarray(direction, dtype=float)


# -- rules (3), (4): reversals, and standstill_speed -------------------------------------

@pytest.mark.parametrize("compiled", DETECTORS)
@pytest.mark.parametrize("vmax, reversals", [(0.15, "bf"), (0.07, "")])
def test_rules_3_4_reverse_only_above_standstill_speed(compiled, vmax, reversals):
    """f/b need |v| >= standstill_speed (0.1 m/s) on both sides of the zero span."""
    t = np.arange(0, 30, 0.05)
    pts = [(0, 0), (1, 2), (5, 2), (6, 0), (7, 0), (8, -vmax), (12, -vmax), (13, 0), (14, 0),
           (15, vmax), (19, vmax), (20, 0), (30, 0)]
    shaft, d = moving(t, pts)
    assert word(detect(build(t, shaft_speed=shaft, direction=d), compiled), only="fb") == \
        "f" + reversals


@pytest.mark.parametrize("compiled", DETECTORS)
def test_a_log_that_starts_at_rest_makes_its_first_drive_forward_an_f(compiled):
    """Forward already selected at the first sample, moving off within a second: f (the
    first cycle of such a log was lost); a log that starts moving has no f there."""
    t = np.arange(0, 10, 0.05)
    shaft, d = moving(t, [(0, 0), (0.5, 0), (1.5, 2), (10, 2)], direction=np.ones(t.shape))
    ev = detect(build(t, shaft_speed=shaft, direction=d), compiled)
    assert word(ev) == "f" and 0.5 <= ev[0].t <= 0.7
    shaft, d = moving(t, [(0, 2), (10, 2)], direction=np.ones(t.shape))
    assert word(detect(build(t, shaft_speed=shaft, direction=d), compiled)) == ""


# -- rules (1), (2): dormant_time (epsilon), stillness tolerances ------------------------

@pytest.mark.parametrize("compiled", DETECTORS)
@pytest.mark.parametrize("still_for, expect", [(4.6, ""), (5.6, "da")])
def test_rule_1_dormant_after_epsilon(compiled, still_for, expect):
    t = np.arange(0, 20, 0.02)
    shaft, d = moving(t, [(0, 2), (3, 2), (3.5, 0), (3.5 + still_for, 0),
                          (4.5 + still_for, 2), (20, 2)])
    ev = detect(build(t, shaft_speed=shaft, direction=d), compiled)
    assert word(ev, only="da") == expect
    if expect:
        # v falls below 0.1 m/s at 3.475 s; a at the first sample moving again
        assert ev[0].t == pytest.approx(3.48, abs=0.03)
        assert ev[1].t == pytest.approx(3.5 + still_for + 0.05, abs=0.03)


@pytest.mark.parametrize("compiled", DETECTORS)
@pytest.mark.parametrize("still_to, expect", [(7.75, ""), (8.0, "da")])
def test_rule_1_still_for_exactly_epsilon_is_dormant(compiled, still_to, expect):
    """Still for epsilon (5 s) or more is dormant: samples every 0.25 s, the machine
    stopped from 3.0 s to ``still_to`` inclusive (4.75 s: not yet; exactly 5.0 s: d)."""
    assert P.dormant_time == 5.0
    t = np.arange(0, 20, 0.25)
    v = np.where((t >= 3.0) & (t <= still_to), 0.0, 2.0)
    ev = detect(build(t, shaft_speed=v / K), compiled)
    assert word(ev, only="da") == expect
    if expect:
        assert ev[0].t == 3.0


@pytest.mark.parametrize("compiled", DETECTORS)
@pytest.mark.parametrize("channel, step, expect", [
    ("lift_angle", 1.8, "da"), ("lift_angle", 2.4, ""),    # still_lift_tol 2 deg
    ("tilt_angle", 5.5, "da"), ("tilt_angle", 6.6, ""),    # still_tilt_tol 6 deg
])
def test_rule_1_flicker_within_the_tolerance_is_still(compiled, channel, step, expect):
    """A sensor flickering by one step stays still; a larger change every second is
    action."""
    t = np.arange(0, 20, 0.05)
    flick = np.where((np.floor(t / 0.3) % 2) == 0, 0.0, step)   # 1 s ago: either level
    ev = detect(build(t, **{channel: flick}), compiled)
    assert word(ev, only="da") == expect


@pytest.mark.parametrize("compiled", DETECTORS)
@pytest.mark.parametrize("v, expect", [(0.07, "da"), (0.15, "")])
def test_rule_1_creeping_below_standstill_speed_is_still(compiled, v, expect):
    t = np.arange(0, 20, 0.05)
    shaft, d = moving(t, [(0, v), (20, v)])
    assert word(detect(build(t, shaft_speed=shaft, direction=d), compiled), only="da") == expect


@pytest.mark.parametrize("compiled", DETECTORS)
def test_a_u_is_action_even_when_the_tilt_moves_slowly(compiled):
    """The bucket tipped through xi slower than the stillness tolerance (a bucket emptied
    in steps): the u ends the dormant period it would lie in (a before u)."""
    t = np.arange(0, 30, 0.05)
    tilt = pw(t, [(0, 0), (8, 0), (20, -36), (30, -36)])    # 3 deg/s: within 6 deg / 1 s
    ev = detect(build(t, tilt_angle=tilt), compiled)
    assert word(ev) == "dauda"
    a, u = ev[1], ev[2]
    assert a.t == u.t == pytest.approx(8 + 20 / 3, abs=0.06)


# -- rule (5): xi and the re-arm ------------------------------------------------------------

@pytest.mark.parametrize("compiled", DETECTORS)
@pytest.mark.parametrize("low, n", [(P.unload_tilt + 1.0, 0), (P.unload_tilt, 0),
                                    (P.unload_tilt - 1.0, 1)])
def test_rule_5_unload_below_xi(compiled, low, n):
    t = np.arange(0, 10, 0.05)
    tilt = pw(t, [(0, 30), (2, 30), (4, low), (6, low), (8, 30), (10, 30)])
    ev = [e for e in detect(build(t, tilt_angle=tilt), compiled) if e.letters == "u"]
    assert len(ev) == n
    if n:   # below xi = -20 deg (at it is not): 50 deg of 51 down, over 2 s
        assert ev[0].t == pytest.approx(2 + 2 * 50 / 51, abs=0.06)


@pytest.mark.parametrize("compiled", DETECTORS)
@pytest.mark.parametrize("back, n", [(P.unload_rearm - 2.0, 1), (P.unload_rearm + 2.0, 3)])
def test_rule_5_rearms_only_above_xi_plus_unload_rearm(compiled, back, n):
    """A bucket shaken while dumping, back up to xi + rearm - 2 deg: one u; back up past
    xi + rearm (a new dump): a u each time."""
    t = np.arange(0, 12, 0.05)
    xi, hi = P.unload_tilt, P.unload_tilt + back
    tilt = pw(t, [(0, 30), (1, 30), (2, xi - 25), (3, hi), (4, xi - 25), (5, hi),
                  (6, xi - 25), (12, xi - 25)])
    ev = [e for e in detect(build(t, tilt_angle=tilt), compiled) if e.letters == "u"]
    assert len(ev) == n


# -- rule (6): alpha, beta, L, the forward leg, the relaxed window -------------------------

def _curl(t, rise_s, dlift, dtilt, t0=8.0):
    lift = pw(t, [(0, -35), (t0, -35), (t0 + rise_s, -35 + dlift), (30, -35 + dlift)])
    tilt = pw(t, [(0, 0), (t0, 0), (t0 + rise_s, dtilt), (30, dtilt)])
    return lift, tilt


@pytest.mark.parametrize("compiled", DETECTORS)
@pytest.mark.parametrize("dlift, dtilt, strict", [
    (P.load_lift + 0.6, P.load_tilt + 1.0, True),
    (P.load_lift - 0.6, P.load_tilt + 20.0, False),   # alpha not exceeded
    (P.load_lift, P.load_tilt + 20.0, False),         # alpha reached, not exceeded
    (P.load_lift + 10.0, P.load_tilt - 1.0, False),   # beta not exceeded
])
def test_rule_6_alpha_and_beta(compiled, dlift, dtilt, strict):
    t = np.arange(0, 30, 0.02)
    shaft, d = moving(t, [(0, 0), (1, -1), (3, -1), (4, 0), (5, 1.5), (8, 0.3), (10, 0),
                          (30, 0)])
    lift, tilt = _curl(t, 1.0, dlift, dtilt)
    ev = detect(build(t, shaft_speed=shaft, direction=d, lift_angle=lift, tilt_angle=tilt),
                compiled)
    ls = [e for e in ev if e.letters == "l"]
    assert any(not e.optional for e in ls) is strict
    if not strict:
        assert not ls      # the relaxed rule has the same alpha and beta


@pytest.mark.parametrize("compiled", DETECTORS)
@pytest.mark.parametrize("rise_s, strict, weak", [
    (1.2, True, True),     # within L = 1.5 s
    (2.6, False, True),    # 10 deg over 2.6 s: 5.8 deg in any 1.5 s; 10 in 4.5 s
    (7.0, False, False),   # 10 deg over 7 s: 6.4 deg in 4.5 s
])
def test_rule_6_window_L_and_the_relaxed_window(compiled, rise_s, strict, weak):
    t = np.arange(0, 30, 0.02)
    shaft, d = moving(t, [(0, 0), (1, -1), (3, -1), (4, 0), (5, 1.5), (8, 0.3), (16, 0.3),
                          (17, 0), (30, 0)])
    lift, tilt = _curl(t, rise_s, 5.0, 10.0)
    ev = detect(build(t, shaft_speed=shaft, direction=d, lift_angle=lift, tilt_angle=tilt),
                compiled)
    ls = [e for e in ev if e.letters == "l"]
    assert any(not e.optional for e in ls) is strict
    assert any(e.optional for e in ls) is weak


@pytest.mark.parametrize("compiled", DETECTORS)
@pytest.mark.parametrize("leg, expect", [("forward", 1), ("stalled_forward", 1),
                                         ("backward", 0), ("stalled_backward", 0)])
def test_rule_6_in_a_forward_leg_only(compiled, leg, expect):
    """v > 0 at the window start as published, widened to a forward leg (the last non-zero
    v positive: a loader stalled against the pile is still going forward)."""
    t = np.arange(0, 30, 0.02)
    sign = 1 if "forward" in leg else -1
    end = 0.0 if "stalled" in leg else 0.4 * sign
    shaft, d = moving(t, [(0, 0), (1, -sign), (3, -sign), (4, 0), (5, 1.5 * sign),
                          (7, 1.5 * sign), (7.5, end), (30, end)])
    lift, tilt = _curl(t, 1.0, 6.0, 20.0)
    ev = detect(build(t, shaft_speed=shaft, direction=d, lift_angle=lift, tilt_angle=tilt),
                compiled)
    assert sum(1 for e in ev if e.letters == "l" and not e.optional) == expect


@pytest.mark.parametrize("compiled", DETECTORS)
def test_rule_6_stamp_and_the_pile_entry(compiled):
    """l is stamped at the window start (L before the condition first holds), while the
    loader may still be driving in; ``enter`` is the distance where it first holds: the
    bucket in the pile."""
    t = np.arange(0, 30, 0.02)
    # 2 m/s to the pile, slowed to 0.3 m/s at 8 s, creeping while the curl runs 8-10 s
    shaft, d = moving(t, [(0, 0), (1, -1), (3, -1), (4, 0), (5, 2.0), (7, 2.0), (8, 0.3),
                          (10, 0.3), (10.5, 0), (30, 0)])
    lift, tilt = _curl(t, 2.0, 8.0, 40.0)
    ev = detect(build(t, shaft_speed=shaft, direction=d, lift_angle=lift, tilt_angle=tilt),
                compiled)
    le = next(e for e in ev if e.letters == "l" and not e.optional)
    held = le.t + P.load_window          # tilt +8 deg after 0.4 s, lift +2 after 0.5 s
    assert held == pytest.approx(8.5, abs=0.05)
    # the stamp 1.5 s before that (7.0 s): still at 2 m/s, 1.3 m before the point the
    # condition holds (1.15 m slowing to the pile, 0.15 m creeping into it)
    v_dist = np.cumsum(np.concatenate(([0], np.diff(t)))
                       * pw(t, [(0, 0), (1, -1), (3, -1), (4, 0), (5, 2.0), (7, 2.0), (8, 0.3),
                                (10, 0.3), (10.5, 0), (30, 0)]))
    assert le.dist == pytest.approx(np.interp(le.t, t, v_dist), abs=0.05)
    assert le.enter == pytest.approx(np.interp(held, t, v_dist), abs=0.05)
    assert le.enter - le.dist == pytest.approx(1.15 + 0.15, abs=0.05)


# -- reversal candidates: reversal_dip_speed, neutral ------------------------------------

@pytest.mark.parametrize("compiled", DETECTORS)
@pytest.mark.parametrize("dip, n", [(P.standstill_speed - 0.05, 2),
                                    (P.standstill_speed + 0.05, 0),
                                    (P.reversal_dip_speed - 0.05, 0),
                                    (P.reversal_dip_speed + 0.1, 0)])
def test_reversal_candidate_below_the_dip_speed_through_standstill(compiled, dip, n):
    """A dip of |v| below reversal_dip_speed with the selector unchanged is a reversal
    candidate only when |v| falls below standstill_speed in it: a machine that reverses
    passes through v = 0; one that slows to a creep and speeds up again did not reverse."""
    t = np.arange(0, 20, 0.02)
    v = pw(t, [(0, 0), (1, -1), (3, -1), (4, 0), (5, 1.5), (7.8, dip), (8.2, dip),
               (9, 1.5), (11, 1.5), (11.8, dip), (12.2, dip), (13, 1.5), (20, 1.5)])
    d = np.where(t < 4, -1.0, 1.0)
    ev = detect(build(t, shaft_speed=np.abs(v) / K, direction=d), compiled)
    assert sum(1 for e in ev if e.letters == "bf") == n


@pytest.mark.parametrize("compiled", DETECTORS)
def test_a_creep_at_the_dip_speed_is_no_reversal(compiled):
    """Pushing up onto a pile at a creep of about reversal_dip_speed, forward selected,
    the noisy speed crossing the dip speed many times (a cleaning): no reversal candidate,
    however often |v| dips below 0.3 m/s, since it never comes near standstill."""
    t = np.arange(0, 20, 0.02)
    rng = np.random.default_rng(3)
    v = pw(t, [(0, 0), (1, 1.5), (5, 1.5), (6, P.reversal_dip_speed), (14, P.reversal_dip_speed),
               (15, 1.5), (20, 1.5)])
    v = v + np.where((t > 6) & (t < 14), rng.uniform(-0.03, 0.03, t.shape[0]), 0.0)
    ev = detect(build(t, shaft_speed=np.abs(v) / K, direction=np.ones_like(t)), compiled)
    low = np.abs(v) < P.reversal_dip_speed
    assert np.count_nonzero(low[1:] != low[:-1]) > 20      # many dips below the dip speed
    assert [e for e in ev if e.letters == "bf"] == []


@pytest.mark.parametrize("compiled", DETECTORS)
@pytest.mark.parametrize("coast, n", [(True, 2), (False, 0)])
def test_a_roll_back_in_neutral_is_a_roll_back_with_forward_selected(compiled, coast, n):
    """Out of the pile in neutral: the shaft turns, the direction reads 0. v keeps the
    sign last selected (neutral_coasting), so the dips give two reversal candidates and
    the distance counts; with v = 0 in neutral (the paper) nothing is seen."""
    t = np.arange(0, 20, 0.02)
    v = pw(t, [(0, 0), (1, -1), (3, -1), (4, 0), (5, 1.5), (8, 0), (9, -1), (11, -1), (12, 0),
               (13, 1.5), (20, 1.5)])
    d = np.where(t < 4, -1.0, np.where((t > 8.1) & (t < 12.0), 0.0, 1.0))
    ev = detect(build(t, shaft_speed=np.abs(v) / K, direction=d), compiled,
                neutral_coasting=coast)
    cands = [e for e in ev if e.letters == "bf"]
    assert len(cands) == n and all(e.sign == 1 for e in cands)
    if coast:   # the roll-back (3 m, counted +3 with the forward sign) is in the distance
        assert cands[1].dist - cands[0].dist == pytest.approx(3.0, abs=0.15)


# -- the matcher: figures 6-8, priority, pause_max, max_duration, max_edits -----------------

def run(events, compiled, patterns=None):
    m = Matcher(patterns or default_patterns(), compiled=compiled)
    out = []
    for e in events:
        out += m.push(e)
    out += m.flush()
    return [(o.pattern.kind, o.word, o.cost) for o in out]


def evs(spec):
    """'f@0 l@2 ...' -> events (distance = time, for r)."""
    out = []
    for tok in spec.split():
        x, t = tok.split("@")
        out.append(Event(float(t), x, False, float(t), 0.0))
    return out


@pytest.mark.parametrize("compiled", MATCHERS)
def test_priority_loading_over_the_cleaning_at_its_end(compiled):
    assert run(evs("f@0 l@2 b@4 f@8 u@12 b@13 f@20"), compiled) == [("loading", "flbfub", 0)]


@pytest.mark.parametrize("compiled", MATCHERS)
@pytest.mark.parametrize("pause, found", [(89.0, True), (90.0, True), (91.0, False)])
def test_loading_absorbs_a_stop_up_to_pause_max(compiled, pause, found):
    """pause_max = 90 s: d ... a inside a loading cycle, up to 90 s, is part of it; a
    longer stop splits it (the stop is then a dormant cycle of its own)."""
    assert default_patterns()[0].pause_max == 90.0
    d = 30.0
    out = run(evs(f"f@0 l@2 b@5 f@9 d@{d} a@{d + pause} u@{d + pause + 8} "
                  f"b@{d + pause + 9} f@{d + pause + 20}"), compiled)
    kinds = [k for k, _, _ in out]
    assert ("loading" in kinds) is found
    assert ("dormant" in kinds) is not found


@pytest.mark.parametrize("compiled", MATCHERS)
@pytest.mark.parametrize("hold, found", [(9.5, True), (10.5, False)])
def test_cleaning_absorbs_a_hold_shorter_than_its_pause_max(compiled, hold, found):
    """A bucket held still for seconds while emptied in steps (rule 1 reads d ... a):
    up to 10 s it is part of the cleaning."""
    out = run(evs(f"f@0 u@3 d@4 a@{4 + hold} u@{6 + hold} b@{8 + hold} f@{20 + hold}"),
              compiled)
    assert (("cleaning", "fudaub", 0) in out) is found


@pytest.mark.parametrize("compiled", MATCHERS)
@pytest.mark.parametrize("spec, kind, w", [
    ("f@0 u@3 u@5 b@6 f@9", "cleaning", "fuub"),
    ("f@0 l@1 u@3 l@4 u@5 b@6 f@9", "cleaning", "flulub"),
    ("f@0 l@2 b@4 f@8 u@12 u@13 b@14 f@20", "loading", "flbfuub"),
])
def test_a_bucket_emptied_in_steps_is_one_dump(compiled, spec, kind, w):
    assert run(evs(spec), compiled) == [(kind, w, 0)]


@pytest.mark.parametrize("compiled", MATCHERS)
@pytest.mark.parametrize("end, found", [(179.0, True), (181.0, False)])
def test_max_duration_of_a_cleaning(compiled, end, found):
    out = run(evs(f"f@0 u@{end - 2} b@{end} f@{end + 10}"), compiled)
    assert (("cleaning", "fub", 0) in out) is found


@pytest.mark.parametrize("compiled", MATCHERS)
@pytest.mark.parametrize("spec, expect", [
    ("f@0 l@2 f@8 u@12 b@13 f@20", [("loading", "flfub", 1)]),     # one b missing
    ("f@0 l@2 l@3 u@12 b@13 f@20", [("cleaning", "fllub", 0)]),    # b and f missing: 2
    ("f@0 l@2 b@4 f@8 b@13 f@20", []),                              # u is never invented
])
def test_max_edits_one_missing_event_and_never_a_u(compiled, spec, expect):
    assert run(evs(spec), compiled) == expect


# -- estimates: psi, equation (7) from the pile, gamma, delta, the standby quantile ------

def test_psi_splits_at_30_m():
    assert P.long_distance == 30.0        # section 4.3.1: "the threshold is set to 30 m"
    for r, kind in ((29.99, "short_loading"), (30.0, "short_loading"),
                    (30.01, "long_loading")):
        assert split_kind("loading", r, P.long_distance) == kind


def test_r_starts_where_the_bucket_is_in_the_pile():
    events = [Event(0, "f", False, 0.0, 0.0), Event(5, "l", False, 10.0, 0.0, 0, 14.0),
              Event(8, "b", False, 14.5, 0.0), Event(12, "f", False, 4.5, 0.0),
              Event(16, "u", False, 15.0, 0.0), Event(17, "b", False, 15.0, 0.0)]
    assert loaded_distance(events, "flbfub") == pytest.approx(1.0)
    assert loaded_distance(events, "flbfub", from_pile=False) == pytest.approx(5.0)


def _lift_phases(hz=50.0):
    """Boom lifted in three phases of falling rate: 10 deg/s at 150 bar, 7.5 deg/s at
    130 bar, 4 deg/s at 100 bar (3 s each), a flat pressure of 20 bar otherwise."""
    t = np.arange(0, 30, 1 / hz)
    knots = [(0, -20), (8, -20), (11, 10), (14, 32.5), (17, 44.5), (30, 44.5)]
    lift = pw(t, knots)
    pls = np.select([(t >= 8) & (t < 11), (t >= 11) & (t < 14), (t >= 14) & (t < 17)],
                    [150.0, 130.0, 100.0], 20.0)
    return t, lift, pls


@pytest.mark.parametrize("compiled", LOADS)
@pytest.mark.parametrize("gamma, expect", [(P.lift_rate_gamma, 140.0), (0.8, 150.0),
                                           (0.3, 127.0)])
def test_equation_9_gamma_selects_the_fast_lift(compiled, gamma, expect):
    """I1 = rate > gamma x max rate: with gamma 0.65 the 10 and 7.5 deg/s phases (mean
    pressure 140 bar), not the 4 deg/s one (0.4 of the maximum); the default is 0.65."""
    assert P.lift_rate_gamma == 0.65
    t, lift, pls = _lift_phases()
    prm = IdentifierParams(lift_rate_gamma=gamma)
    p = estimate_pressure(t, lift, pls, 7.0, 20.0, prm, robust=False, compiled=compiled)
    assert p == pytest.approx(expect, abs=3.0)


@pytest.mark.parametrize("compiled", LOADS)
@pytest.mark.parametrize("delta, expect", [(P.pressure_delta, 140.0), (0.9, 150.0)])
def test_equation_10_delta_gates_the_pressure(compiled, delta, expect):
    """I2 = pLs > delta x max: with delta 0.5 all three phases pass the pressure gate (100
    of 150 bar), so gamma alone decides; with 0.9 only the 150 bar phase."""
    assert P.pressure_delta == 0.5
    t, lift, pls = _lift_phases()
    p = estimate_pressure(t, lift, pls, 7.0, 20.0, IdentifierParams(pressure_delta=delta),
                          robust=False, compiled=compiled)
    assert p == pytest.approx(expect, abs=3.0)


def _idle_pressures(n=2000, floor=22.0, seed=3):
    """Idle pump pressure: 30% of the samples at the standby floor (+-0.5 bar noise), 70%
    lifted by the steering (30-80 bar)."""
    rng = np.random.default_rng(seed)
    steer = rng.random(n) < 0.7
    pls = np.where(steer, rng.uniform(30, 80, n), floor + rng.normal(0, 0.5, n))
    return pls, np.ones(n, dtype=bool)


@pytest.mark.parametrize("compiled", LOADS)
def test_standby_is_the_floor_of_the_idle_pressure(compiled):
    """The 20th percentile of the idle pump pressure: the floor, not the median (steering
    lifts most idle samples above it)."""
    assert STANDBY_QUANTILE == 0.2
    pls, idle = _idle_pressures()
    sb = standby_pressure(pls, idle, compiled)
    assert sb == pytest.approx(22.0, abs=1.0)
    assert np.median(pls) > 40.0          # the median would read the steering
    assert standby_pressure(pls[:49], idle[:49], compiled) is None   # MIN_IDLE samples


@pytest.mark.parametrize("compiled", LOADS)
@pytest.mark.parametrize("level, expect", [(22.3, 22.5), (22.0, 22.5), (22.99, 22.5),
                                           (23.0, 23.5)])
def test_standby_is_read_to_the_middle_of_its_1_bar_bin(compiled, level, expect):
    """A constant idle pressure reads as the middle of its 1 bar histogram bin [k, k+1):
    within half a bar of the truth."""
    assert standby_pressure(np.full(200, level), np.ones(200, dtype=bool), compiled) == \
        pytest.approx(expect)


def test_the_robust_spread_is_1_4826_median_absolute_deviations():
    """The spread of the lift-window samples (robust): 1.4826 x their MAD. Pressures
    cycling 146/150/154 bar: median 150, MAD 4, spread 5.930; the plain one their
    standard deviation (3.27)."""
    t = np.arange(0, 10, 0.02)
    lift = np.interp(t, [0, 3, 7, 10], [0, 0, 40, 40])
    pat = np.array([146.0, 150.0, 154.0])[np.arange(t.shape[0]) % 3]
    pls = np.where((t > 3) & (t < 7), pat, 20.0)
    p, spread, n = load.pressure_stats(t, lift, pls, 2.0, 8.0, P, robust=True)
    assert p == pytest.approx(150.0) and spread == pytest.approx(1.4826 * 4.0)
    assert n > 100
    _, plain, _ = load.pressure_stats(t, lift, pls, 2.0, 8.0, P, robust=False)
    assert plain == pytest.approx(np.sqrt(32 / 3), rel=0.02)


@pytest.mark.parametrize("compiled", LOADS)
def test_the_margin_is_subtracted_only_where_the_profile_says_so(compiled):
    """pump_margin = "standby": p_theta = estimate - the standby floor measured online."""
    t, lift, pls = _lift_phases()
    idle = (t < 7.5) | (t > 17.5)
    pls = pls.copy()
    pls[idle] = _idle_pressures(int(idle.sum()))[0]
    out = {}
    for margin in ("none", "standby"):
        est = LoadEstimator(IdentifierParams(), LoadModel(a=0.03, b=0.0, pump_margin=margin),
                            compiled)
        est.update(t, lift, pls, idle)
        out[margin] = est.estimate(8.0, 20.0)[1]
    assert out["none"] - out["standby"] == pytest.approx(22.0, abs=1.0)


# -- simulated cycles on both sides of psi, pause_max and xi ----------------------------

DUR = 1500.0


def _identify(sc, seed):
    sim = simulate(dataclasses.replace(sc, seed=seed, duration=DUR))
    prof = profile_of(sim)
    return sim, prof, identify(samples_of(sim), prof)


def _pairs(cycles, truth, kinds):
    from agent.evaluate import iou
    for tr in truth:
        if tr["kind"] not in kinds:
            continue
        best = max(cycles, key=lambda c: iou(c.start, c.end, tr["start"], tr["end"]))
        if iou(best.start, best.end, tr["start"], tr["end"]) >= 0.5:
            yield tr, best
        else:
            yield tr, None


def test_simulated_loaded_distances_either_side_of_psi():
    """Carries of 22-38 m loaded distance (r of short and long cycles meet at psi): each
    cycle is short or long by its true r (a band of 1 m around psi left out), and r is
    measured within 1.5 m."""
    sc = Scenario("psi", "intermediate", "gravel", "medium", stop_prob=0.0)
    sides, errs = {"short_loading": 0, "long_loading": 0}, []
    for seed in (41, 42):
        sim, prof, cycles = _identify(sc, seed)
        for tr, c in _pairs(cycles, sim.truth, ("short_loading", "long_loading")):
            assert c is not None, tr
            errs.append(abs(c.distance - tr["distance"]))
            if abs(tr["distance"] - 30.0) > 1.0:
                assert c.kind == tr["kind"], (tr, c)
                sides[tr["kind"]] += 1
    assert min(sides.values()) >= 8            # both sides of psi well represented
    assert np.median(errs) <= 1.0 and np.percentile(errs, 90) <= 1.5


@pytest.mark.parametrize("stop, found", [((80.0, 88.0), True), ((92.0, 100.0), False)])
def test_simulated_stops_either_side_of_pause_max(stop, found):
    """A stop during a long carry: just under pause_max (90 s) the cycle is one long
    loading cycle; just over it the stop splits the cycle, which is not reported."""
    sc = Scenario("stops", "intermediate", "gravel", "long", stop_prob=1.0, stop_time=stop)
    n = hit = 0
    for seed in (43, 44):
        sim, prof, cycles = _identify(sc, seed)
        for tr, c in _pairs(cycles, sim.truth, ("long_loading",)):
            if "stop" not in tr:
                continue
            assert stop[0] <= tr["stop"] <= stop[1]
            n += 1
            hit += c is not None and c.kind == "long_loading"
    assert n >= 8
    assert (hit / n >= 0.95) if found else (hit == 0)


def test_simulated_dump_shaking_across_xi_gives_one_u():
    """The bucket shaken while dumping, back across xi but not past xi + unload_rearm:
    one u per cycle, every such cycle found."""
    sc = Scenario("xi", "beginner", "shot_rock", "short", flags=("xi_shake",), flag_prob=1.0)
    n = 0
    for seed in (45, 46):
        sim, prof, cycles = _identify(sc, seed)
        for tr, c in _pairs(cycles, sim.truth, ("short_loading",)):
            if "xi_shake" not in tr.get("flags", ()):
                continue
            n += 1
            assert c is not None and c.kind == "short_loading", tr
            assert c.events.count("u") == 1, c.events
    assert n >= 20
