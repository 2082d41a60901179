"""Event rules (1)-(6) on hand-built signals, at several sample rates."""

from __future__ import annotations

import numpy as np
import pytest

from agent.events.detector import EventDetector
from agent.events.preprocess import Preprocessor
from shared.profile import IdentifierParams
from tests.conftest import build

K = 0.05  # metres per shaft radian


def pw(t, points):
    """Piecewise-linear signal through (time, value) points."""
    xs, ys = zip(*points, strict=True)
    return np.interp(t, xs, ys)


def detect(s, params=None, chunk=None):
    params = params or IdentifierParams()
    pre, det = Preprocessor(K), EventDetector(params)
    out = []
    parts = [s] if chunk is None else list(s.chunks(chunk))
    for part in parts:
        out += det.update(pre.update(part))
    return out + det.flush()


def letters(events, optional=False, only="abdflu"):
    return "".join(e.letters for e in events
                   if (optional or not e.optional) and e.letters in only)


def speed(t, points):
    """Signed speed (m/s) points -> shaft speed magnitude and the selected direction
    (the sign of the motion, held through standstills, the first one back-filled)."""
    v = pw(t, points)
    sgn = np.sign(v)
    nz = np.flatnonzero(sgn)
    idx = np.maximum.accumulate(np.where(sgn != 0, np.arange(len(v)), 0))
    d = sgn[idx]
    d[: nz[0]] = sgn[nz[0]]
    return np.abs(v) / K, d


@pytest.mark.parametrize("hz", [10, 20, 50])
def test_rules_3_4_reversals(hz):
    t = np.arange(0, 20, 1 / hz)
    shaft, d = speed(t, [(0, 0), (1, -2), (4, -2), (5, 0), (6, 0), (7, 2), (10, 2), (11, 0),
                         (12, -2), (15, -2), (16, 0)])
    ev = [e for e in detect(build(t, shaft_speed=shaft, direction=d)) if e.letters in "fb"]
    assert letters(ev) == "fb"
    f, b = ev
    assert f.t == pytest.approx(6.05, abs=1 / hz + 0.01)   # v exceeds 0.1 m/s
    assert b.t == pytest.approx(11.05, abs=1 / hz + 0.01)


def test_direction_switch_at_speed_is_immediate():
    t = np.arange(0, 6, 0.05)
    shaft = np.full(t.shape, 20.0)
    d = np.where(t < 3, 1.0, -1.0)
    ev = detect(build(t, shaft_speed=shaft, direction=d))
    assert letters(ev) == "b" and ev[0].t == pytest.approx(3.0)


@pytest.mark.parametrize("hz", [10, 20, 50])
def test_rule_1_2_dormant_survives_one_step_flicker(hz):
    rng = np.random.default_rng(1)
    t = np.arange(0, 40, 1 / hz)
    shaft, d = speed(t, [(0, 2), (5, 2), (6, 0), (30, 0), (31, 2), (40, 2)])
    lift = np.where(rng.random(t.shape) < 0.3, -20.5, -20.0)   # one 0.5 deg step
    tilt = np.where(rng.random(t.shape) < 0.3, 5.0, 0.0)       # one 5 deg level
    ev = detect(build(t, shaft_speed=shaft, direction=d, lift_angle=lift, tilt_angle=tilt))
    assert letters(ev) == "da"
    dd, a = ev
    # still from about 6 s (speed < 0.1 m/s) + the 1 s still window; active again at 30 s
    assert 5.8 <= dd.t <= 7.2
    assert a.t == pytest.approx(30.05, abs=1 / hz + 0.01)


def test_short_stop_gives_no_dormant():
    t = np.arange(0, 20, 0.05)
    shaft, d = speed(t, [(0, 2), (5, 2), (6, 0), (9, 0), (10, 2), (20, 2)])
    assert letters(detect(build(t, shaft_speed=shaft, direction=d))) == ""


def test_boom_motion_while_standing_activates():
    t = np.arange(0, 30, 0.05)
    lift = pw(t, [(0, -30), (15, -30), (17, 0), (30, 0)])
    ev = detect(build(t, lift_angle=lift))
    assert letters(ev) == "dada"   # dormant from the start, boom lifted, dormant again
    assert 15.0 <= ev[1].t <= 15.6


def test_rule_5_one_unload_despite_shaking():
    t = np.arange(0, 30, 0.05)
    tilt = pw(t, [(0, 40), (2, 40), (3, -50), (3.5, -30), (4, -50), (4.5, -30), (5, -50),
                  (10, -50), (12, 40), (20, 40), (21, -50), (30, -50)])
    ev = [e for e in detect(build(t, tilt_angle=tilt)) if e.letters == "u"]
    assert letters(ev) == "uu"
    assert ev[0].t == pytest.approx(2 + 60 / 90, abs=0.06)  # crosses xi = -20 deg


@pytest.mark.parametrize("hz", [10, 20, 50])
def test_rule_6_loading_stamped_at_window_start(hz):
    t = np.arange(0, 20, 1 / hz)
    shaft, d = speed(t, [(0, 0), (1, -1), (3, -1), (4, 0), (5, 1.5), (8, 0.3), (10, 0),
                         (20, 0)])
    lift = pw(t, [(0, -35), (8, -35), (10, -20), (20, -20)])
    tilt = pw(t, [(0, 0), (8, 0), (10, 40), (20, 40)])
    ev = detect(build(t, shaft_speed=shaft, direction=d, lift_angle=lift, tilt_angle=tilt))
    assert letters(ev) == "flda"   # standing still with the bucket up: dormant at the end
    l_ev = [e for e in ev if not e.optional][1]
    # the condition first holds about 0.6 s into the curl; stamped L = 1.5 s earlier
    assert 6.6 <= l_ev.t <= 7.6


def test_no_loading_in_a_backward_leg():
    t = np.arange(0, 20, 0.05)
    shaft, d = speed(t, [(0, 0), (1, -1), (12, -1), (13, 0), (20, 0)])
    lift = pw(t, [(0, -35), (8, -35), (10, -20), (20, -20)])
    tilt = pw(t, [(0, 0), (8, 0), (10, 40), (20, 40)])
    ev = detect(build(t, shaft_speed=shaft, direction=d, lift_angle=lift, tilt_angle=tilt))
    assert "l" not in letters(ev, optional=True)


def test_shaken_bucket_gives_a_weak_loading_event():
    t = np.arange(0, 20, 0.05)
    shaft, d = speed(t, [(0, 0), (1, -1), (3, -1), (4, 0), (5, 1), (14, 0.2), (20, 0.2)])
    # the bucket is curled in small steps and shaken back: never +8 deg within 1.5 s
    pts = [(0, 0), (6, 0)]
    tilt_now = 0.0
    for k in range(8):
        tilt_now += 6
        pts += [(6.5 + k, tilt_now), (7 + k, tilt_now - 2)]
        tilt_now -= 2
    tilt = pw(t, pts + [(20, tilt_now)])
    lift = pw(t, [(0, -35), (6, -35), (14, -25), (20, -25)])
    ev = detect(build(t, shaft_speed=shaft, direction=d, lift_angle=lift, tilt_angle=tilt))
    assert letters(ev) == "f"
    weak = [e for e in ev if e.optional and e.letters == "l"]
    assert len(weak) >= 1


def test_speed_dip_with_selector_unchanged_is_a_reversal_candidate():
    t = np.arange(0, 20, 0.05)
    # forward into the pile, rolls back with forward still selected, drives forward again
    v = pw(t, [(0, 0), (1, -1), (3, -1), (4, 0), (5, 1.5), (8, 0), (9, -1), (11, -1), (12, 0),
               (13, 1.5), (20, 1.5)])
    d = np.where(t < 4, -1.0, 1.0)
    ev = detect(build(t, shaft_speed=np.abs(v) / K, direction=d))
    assert letters(ev) == "f"
    cands = [e for e in ev if e.letters == "bf"]
    assert len(cands) == 2 and all(e.optional and e.sign == 1 for e in cands)
    assert 8.0 <= cands[0].t <= 8.5 and 12.0 <= cands[1].t <= 12.5


def test_late_events_are_released_in_time_order():
    """l is decided L seconds late and d epsilon seconds late, yet output is sorted."""
    t = np.arange(0, 40, 0.02)
    shaft, d = speed(t, [(0, 0), (1, -1), (3, -1), (4, 0), (5, 1.5), (8, 0.5), (9.0, 0.5),
                         (9.3, -1), (12, -1), (13, 0), (40, 0)])
    lift = pw(t, [(0, -35), (8, -35), (9.3, -25), (40, -25)])
    tilt = pw(t, [(0, 0), (8, 0), (9.3, 40), (40, 40)])
    s = build(t, shaft_speed=shaft, direction=d, lift_angle=lift, tilt_angle=tilt)
    for chunk in (None, 1, 7, 50):
        ev = detect(s, chunk=chunk)
        assert letters(ev) == "flbda"
        assert [e.t for e in ev] == sorted(e.t for e in ev)
        assert ev[1].t < ev[2].t   # l (stamped early) before b (decided first)


def test_nan_gaps_are_held_and_duplicates_dropped():
    t = np.arange(0, 10, 0.1)
    tilt = pw(t, [(0, 40), (5, 40), (6, -50), (10, -50)])
    tilt[52:55] = np.nan
    s = build(np.concatenate((t[:30], t[29:])), tilt_angle=np.concatenate((tilt[:30], tilt[29:])))
    ev = detect(s)
    assert letters(ev, only="u") == "u"
    assert ev[[e.letters for e in ev].index("u")].t == pytest.approx(5.7, abs=0.11)
