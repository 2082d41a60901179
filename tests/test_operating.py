"""Operating hours on board: hand-built signals, and any chunking gives the same."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.operating import OperatingMeter

H = 1765699200      # a UTC hour start


def test_an_hour_of_idling_then_engine_off_then_a_gap():
    t = np.concatenate([H + np.arange(0, 1800, 0.1),          # 30 min, engine at 6 l/h
                        H + 1800 + np.arange(0, 600, 0.1),    # 10 min, engine off
                        H + 3000 + np.arange(0, 1200, 0.1)])  # after a 10-min silence
    fr = np.concatenate([np.full(18000, 6.0), np.zeros(6000), np.full(12000, 12.0)])
    m = OperatingMeter()
    m.update(t, fr)
    rows = dict((h, v) for h, *v in m.report())
    logged, engine, fuel = rows[H]
    # 1800 + 600 s logged in the first 40 minutes, then 600 s (H+3000..H+3600)
    assert logged == pytest.approx(1800 + 600 + 600 - 0.1, abs=0.2)
    assert engine == pytest.approx(1800 + 600, abs=0.2)
    assert fuel == pytest.approx(6 * 0.5 + 12 * 600 / 3600, abs=0.01)
    assert rows[H + 3600][0] == pytest.approx(600 - 0.1, abs=0.2)   # the next hour


def test_repeated_and_backward_stamps_and_nan_rates():
    t = np.array([H + 0.0, H + 1.0, H + 1.0, H + 0.5, H + 2.0, np.nan, H + 3.0])
    fr = np.array([3.6, np.nan, 7.2, 7.2, 3.6, 3.6, 3.6])
    m = OperatingMeter()
    m.update(t, fr)
    (hour, logged, engine, fuel), = m.report()
    assert hour == H and logged == pytest.approx(3.0) and engine == pytest.approx(3.0)
    # rates 3.6 (held over the NaN) on every kept interval: 3 s at 1 ml/s
    assert fuel == pytest.approx(3 * 3.6 / 3600)


def test_reports_replace_and_finished_hours_are_forgotten():
    m = OperatingMeter()
    m.update(H + np.arange(0, 100, 1.0), np.full(100, 10.0))
    first = m.report()
    assert [r[0] for r in first] == [H] and first[0][1] == pytest.approx(99.0)
    m.update(H + np.arange(100, 3700, 1.0), np.full(3600, 10.0))
    second = dict((h, v) for h, *v in m.report())
    assert second[H][0] == pytest.approx(3600.0)          # the whole hour, not an increment
    assert second[H + 3600][0] == pytest.approx(99.0)
    assert [r[0] for r in m.report()] == [H + 3600]        # H is over and reported


@settings(max_examples=50, deadline=None)
@given(cuts=st.lists(st.integers(0, 20000), max_size=40), seed=st.integers(0, 2**31))
def test_any_chunking_gives_the_hours_of_the_whole(cuts, seed):
    rng = np.random.default_rng(seed)
    n = 20000
    dt = rng.choice([0.02, 0.02, 0.02, 0.0, 7.0], size=n, p=[0.5, 0.3, 0.18, 0.015, 0.005])
    t = H - 100.0 + np.cumsum(dt) + rng.normal(0, 0.001, n)
    fr = np.where(rng.uniform(size=n) < 0.01, np.nan, rng.choice([0.0, 8.0], size=n))
    whole = OperatingMeter()
    whole.update(t, fr)
    a = whole.report()
    parts = OperatingMeter()
    edges = sorted({0, n, *[c % (n + 1) for c in cuts]})
    got: dict[int, tuple] = {}
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        parts.update(t[lo:hi], fr[lo:hi])
        if rng.uniform() < 0.3:
            got.update((h, tuple(v)) for h, *v in parts.report())
    got.update((h, tuple(v)) for h, *v in parts.report())
    want = {h: tuple(v) for h, *v in a}
    assert got.keys() == want.keys()
    for h in want:
        assert got[h] == pytest.approx(want[h], abs=1e-5)


def test_one_sample_at_a_time_gives_the_hours_of_the_whole():
    rng = np.random.default_rng(3)
    n = 5000
    t = H - 30.0 + np.cumsum(rng.choice([0.02, 0.0, 6.0], size=n, p=[0.97, 0.02, 0.01]))
    fr = np.where(rng.uniform(size=n) < 0.05, np.nan, rng.choice([0.0, 9.0], size=n))
    fr[:3] = np.nan
    whole, single = OperatingMeter(), OperatingMeter()
    whole.update(t, fr)
    for i in range(n):
        single.update(t[i:i + 1], fr[i:i + 1])
    a, b = whole.report(), single.report()
    assert [r[0] for r in a] == [r[0] for r in b] and len(a) == 2
    for x, y in zip(a, b, strict=True):
        assert x[1:] == pytest.approx(y[1:], abs=1e-6)
