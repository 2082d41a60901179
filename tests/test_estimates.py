"""Estimators: loaded distance r (7), short/long split, bucket load (9)-(12), fuel."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.estimates import load
from agent.estimates.distance import loaded_distance, split_kind, unload_window
from agent.estimates.load import LoadEstimator, estimate_pressure, standby_pressure
from agent.events.detector import Event
from shared.profile import IdentifierParams, LoadModel


def ev(t, letters, dist, optional=False, sign=0):
    return Event(t, letters, optional, dist, 0.0, sign)


def test_r_is_the_integral_from_first_l_to_u():
    events = [ev(0, "f", 0), ev(5, "l", 10), ev(6, "l", 11), ev(8, "b", 12), ev(12, "f", 2),
              ev(30, "u", 95), ev(31, "b", 95)]
    assert loaded_distance(events, "fllbfub") == pytest.approx(85.0)
    assert split_kind("loading", 85.0, 30.0) == "long_loading"
    assert split_kind("loading", 30.0, 30.0) == "short_loading"
    assert split_kind("loading", -3.0, 30.0) == "short_loading"
    assert loaded_distance(events[:1], "f") is None


def test_r_corrects_a_roll_back_misread_as_forward():
    # rolled back 10 m with forward selected (counted +10), then 12 m forward to the hauler
    events = [ev(0, "f", 0), ev(5, "l", 10), ev(8, "bf", 11, True, +1),
              ev(14, "bf", 21, True, +1), ev(20, "u", 33), ev(21, "b", 33)]
    raw = events[4].dist - events[1].dist
    assert raw == pytest.approx(23.0)
    assert loaded_distance(events, "flbfub") == pytest.approx(3.0)


def test_unload_window_starts_at_the_reversal_out_of_the_pile():
    events = [ev(0, "f", 0), ev(5, "l", 0), ev(8, "b", 0), ev(12, "f", 0), ev(14, "b", 0),
              ev(15, "f", 0), ev(20, "u", 0), ev(21, "b", 0)]
    assert unload_window(events, "flbfbfub") == (8, 20)


def lift_profile(hz, p_theta, margin, accel_spike=40.0):
    """Boom lifted from -20 to +35 deg between 10 s and 16 s; pump = lift + margin."""
    t = np.arange(0, 25, 1 / hz)
    lift = np.interp(t, [0, 10, 16, 25], [-20, -20, 35, 35])
    rate = np.gradient(lift, t)
    lifting = rate > 0.5
    pls = np.where(lifting, p_theta + margin, margin)
    pls = pls + np.where((t > 10) & (t < 10.4), accel_spike, 0.0)  # start-of-lift transient
    return t, lift, pls


@pytest.mark.parametrize("hz", [10, 20, 50])
def test_pressure_estimate_equations_9_to_11(hz):
    t, lift, pls = lift_profile(hz, 180.0, 20.0)
    p = estimate_pressure(t, lift, pls, 8.0, 18.0, IdentifierParams())
    # pLs = p_theta + margin during the lift; the mean of (11) also takes in part of
    # the start-of-lift transient
    assert 200.5 < p < 204.0
    robust = estimate_pressure(t, lift, pls, 8.0, 18.0, IdentifierParams(), robust=True)
    assert robust == pytest.approx(200.0, abs=0.01)


def test_no_lift_gives_no_estimate():
    t = np.arange(0, 20, 0.05)
    assert estimate_pressure(t, np.zeros_like(t), np.full_like(t, 30.0), 2, 18,
                             IdentifierParams()) is None


@pytest.mark.parametrize("method,margin,expected", [
    ("paper", "none", 0.031 * 202 - 1.9), ("paper", "standby", 0.031 * 202 - 1.9),
    ("robust", "none", 0.031 * 200 - 1.9),          # the sensor reads p_theta: as is
    ("robust", "standby", 0.031 * 180 - 1.9),       # a pump margin: subtracted
    ("standby", "none", 0.031 * 180 - 1.9)])
def test_load_estimator_with_and_without_standby_correction(method, margin, expected):
    """pLs = 180 bar in the lift cylinder + a 20 bar margin: the standby pressure is
    subtracted only where the profile says the sensor reads a pump margin."""
    params = IdentifierParams(load_method=method)
    est = LoadEstimator(params, LoadModel(a=0.031, b=-1.9, pump_margin=margin))
    t, lift, pls = lift_profile(20, 180.0, 20.0)
    still = (t < 9) | (t > 17)
    # feed in pieces: the estimator is streaming
    for i in range(0, len(t), 37):
        sl = slice(i, i + 37)
        est.update(t[sl], lift[sl], pls[sl], still[sl])
    assert est.standby(at=25.0) == pytest.approx(20.0, abs=1.0)
    load, p = est.estimate(8.0, 18.0)
    assert load == pytest.approx(expected, abs=0.08)


def test_history_is_bounded():
    params = IdentifierParams(history=240.0)
    est = LoadEstimator(params, LoadModel(a=0.03, b=0.0))
    for k in range(200):
        t = np.arange(k * 10.0, (k + 1) * 10.0, 0.02)
        z = np.zeros_like(t)
        est.update(t, z, z, np.zeros_like(t, dtype=bool))
    # history before the chunk, plus the chunk (500 samples: kept as one block of its own)
    assert est.samples() * 0.02 <= 240.0 + 2 * 10.0 + 0.1
    t, _, _ = est.window(0.0, 1e9)
    assert t[0] >= 1990.0 - 240.0 - 10.0


@pytest.mark.skipif(not load.available(), reason="compiled load estimator not in use")
@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 3000), robust=st.booleans(),
       rate=st.sampled_from([10.0, 20.0, 50.0]), decimals=st.integers(0, 2))
def test_compiled_load_estimate_equals_the_reference(seed, n, robust, rate, decimals):
    """Equations (9)-(11) and the standby quantile: the C core and numpy agree on any
    window (jittered times, lifts or none, quantised pressures with ties)."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.5, 1.5, n) / rate)
    lift = np.cumsum(rng.normal(0, 0.5, n)) + rng.uniform() * np.linspace(0, 40, n)
    pls = np.round(rng.uniform(0, 250, n), decimals)
    t_b = float(rng.uniform(t[0] - 1, t[-1]))
    t_u = float(rng.uniform(t_b, t[-1] + 1))
    params = IdentifierParams()
    a = estimate_pressure(t, lift, pls, t_b, t_u, params, robust, compiled=True)
    b = estimate_pressure(t, lift, pls, t_b, t_u, params, robust, compiled=False)
    assert (a is None) == (b is None)
    if a is not None:
        assert a == pytest.approx(b, rel=1e-12, abs=1e-9)
    idle = rng.uniform(size=n) < 0.7
    pls[rng.uniform(size=n) < 0.01] = -3.0
    assert standby_pressure(pls, idle, compiled=True) == \
        standby_pressure(pls, idle, compiled=False)


@pytest.mark.skipif(not load.available(), reason="compiled load estimator not in use")
@pytest.mark.parametrize("method,rate", [("standby", 20), ("standby", 50), ("paper", 10)])
def test_compiled_load_estimator_chooses_the_windows_of_the_reference(method, rate):
    """The whole LoadEstimator.estimate, window choice included (the look back for the
    lift when [t_b, t_u] holds none, the standby window), in C and in numpy, on the
    signals of a simulated log and windows anywhere in its on-board history."""
    from agent.events.frontend import make_frontend
    from agent.simulate.generate import Scenario, simulate
    from tests.conftest import profile_of, samples_of
    sim = simulate(Scenario("w", "beginner", "shot_rock", "mixed", duration=400,
                            rate_hz=rate, slope_roll=0.3, seed=rate))
    s, prof = samples_of(sim), profile_of(sim)
    params = IdentifierParams(load_method=method)
    fe = make_frontend(params, prof.metres_per_shaft_rad)
    est = LoadEstimator(params, prof.load_model)
    for part in s.chunks(37):
        k, _ = fe.update(part)
        est.update(k.t, k.lift, k.pls, k.steady)
    t1 = float(s.t[-1]) - 3.0
    t0 = t1 - params.history + 40.0
    rng = np.random.default_rng(rate)
    looked_back = 0
    for _ in range(300):
        t_b = float(rng.uniform(t0, t1 - 1.0))
        t_u = float(min(t_b + rng.exponential(8.0), t1))
        a = est._estimate_compiled(t_b, t_u, 2.0)
        b = est._estimate(t_b, t_u, 2.0)
        assert (a.load is None) == (b.load is None), (t_b, t_u)
        if a.load is not None:
            # the spread and count of the samples used too (the load's uncertainty)
            assert (a.load, a.pressure, a.spread, a.rate) == pytest.approx(
                (b.load, b.pressure, b.spread, b.rate), rel=1e-12, abs=1e-9), (t_b, t_u)
            assert a.samples == b.samples > 0
        _, lift, _ = est.window(t_b, t_u + 2.0)
        looked_back += bool(lift.shape[0]) and np.ptp(lift) < load.MIN_LIFT and \
            a.load is not None
    assert method == "paper" or looked_back > 5     # the look back was exercised
