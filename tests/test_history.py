"""The on-board sample history: the same samples whatever the chunking, memory bounded
by the span, not by the number of chunks (a live source gives one sample a chunk)."""

from __future__ import annotations

import pickle

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.history import History
from agent.ring import SignalRing
from shared.signals import Samples

DTYPES = {"t": np.float64, "x": np.float64, "idle": np.bool_}


def chunk(t):
    return {"t": t, "x": np.sin(t), "idle": (t.astype(int) % 3) == 0}


def fill(cuts, n=5000, span=30.0, block=256):
    t = np.arange(n) * 0.02
    h = History(DTYPES, block=block)
    edges = sorted({0, n, *[c % (n + 1) for c in cuts]})
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        h.append(chunk(t[a:b]))
        h.drop_before(float(t[b - 1]) - span)
    return h, t


@settings(max_examples=60, deadline=None)
@given(cuts=st.lists(st.integers(0, 10**6), max_size=300),
       t0=st.floats(0, 100), width=st.floats(0, 60))
def test_any_chunking_holds_the_same_recent_samples(cuts, t0, width):
    whole, t = fill([])
    parts, _ = fill(cuts)
    horizon = float(t[-1]) - 30.0
    lo = max(t0, horizon)
    a = whole.columns(lo, lo + width, ("t", "x", "idle"))
    b = parts.columns(lo, lo + width, ("t", "x", "idle"))
    for u, v in zip(a, b, strict=True):
        assert np.array_equal(u, v)
    sel = (t >= lo) & (t <= lo + width)
    assert np.array_equal(a[0], t[sel])
    assert b[2].dtype == np.bool_


def test_one_sample_chunks_cost_their_values_only():
    h = History(DTYPES, block=1024)
    t = np.arange(200_000) * 0.02            # 4000 s at 50 Hz, one sample a chunk
    for i in range(t.shape[0]):
        h.append(chunk(t[i:i + 1]))
        if i % 50 == 0:
            h.drop_before(float(t[i]) - 300.0)
    assert len(h) <= 300 * 50 + 2 * 1024
    assert len(h._blocks) <= 300 * 50 // 1024 + 3
    assert len(pickle.dumps(h)) < (300 * 50 + 3 * 1024) * 17 + 4096   # 2 floats + a bool


def test_views_stay_valid_while_blocks_fill():
    h = History(DTYPES, block=64)
    t = np.arange(100) * 0.1
    h.append(chunk(t[:10]))
    first = h.columns(0.0, 0.5, ("t",))[0].copy()
    view = h.columns(0.0, 0.5, ("t",))[0]
    for i in range(10, 100):
        h.append(chunk(t[i:i + 1]))
    assert np.array_equal(view, first)
    assert h.columns(-1.0, 100.0, ("t",))[0].shape[0] == 100
    assert h.columns(50.0, 60.0, ("x",))[0].shape[0] == 0
    h.drop_before(1e9)
    assert len(h) == 0 and h.first_t() is None


def test_signal_ring_keeps_ten_minutes_of_live_samples_in_little_memory():
    ring = SignalRing(seconds=600.0)
    n = 40 * 60 * 50                      # 40 minutes at 50 Hz, one sample a chunk
    t = np.arange(n) * 0.02
    cols = {c: np.full(n, 1.5) for c in ("shaft_speed", "direction", "gear", "lift_angle",
                                          "tilt_angle", "ls_pressure", "fuel_rate")}
    for i in range(0, n):
        ring.add(Samples(t=t[i:i + 1], **{c: a[i:i + 1] for c, a in cols.items()}), 1000.0)
    ring.cycle(7, 1000.0 + t[-3000], 1000.0 + t[-2000])
    ring.cycle(1, 1000.0 + t[10], 1000.0 + t[20])     # long gone
    got = ring.get("m1", 7)
    assert got is not None and len(got.values[0]) == 1001
    assert ring.get("m1", 1) is None
    assert len(ring._hist) <= 600 * 50 + 2 * 1024
    assert len(pickle.dumps(ring._hist)) < 8 * 8 * (600 * 50 + 3 * 1024) + 8192
