"""The on-board Butterworth design, its steady-state start and both zero-phase filter
paths against scipy.signal, an implementation of their own (scipy is not on board)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import butter, sosfilt, sosfilt_zi, sosfreqz

from agent.estimates import load
from agent.estimates.lowpass import butter_lowpass_sos, filtfilt_sos, sos_step_zi

#: the zero-phase filter of each implementation in use: the numpy reference always,
#: the compiled core where it was built
FILTFILT = {"reference": lambda sos, zi, x: load._filtfilt(sos, zi, x, compiled=False)}
if load.available():
    FILTFILT["compiled"] = lambda sos, zi, x: load._filtfilt(sos, zi, x, compiled=True)


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("wn", [0.02, 0.1, 0.45])
def test_design_matches_scipy(order, wn):
    ours = butter_lowpass_sos(order, wn)
    ref = butter(order, wn, output="sos")
    w = np.linspace(0, np.pi, 64)
    np.testing.assert_allclose(np.abs(sosfreqz(ours, w)[1]), np.abs(sosfreqz(ref, w)[1]),
                               atol=1e-10)
    # the steady-state start: scipy's for the same sections, and a step passes unchanged
    np.testing.assert_allclose(sos_step_zi(ours), sosfilt_zi(ours), atol=1e-12)
    np.testing.assert_allclose(sosfilt(ours, np.ones(400), zi=sos_step_zi(ours))[0],
                               np.ones(400), atol=1e-9)


def _scipy_filtfilt(sos: np.ndarray, zi: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Forward then backward with scipy.signal.sosfilt, each started in steady state."""
    fwd, _ = sosfilt(sos, x, zi=zi * x[0])
    back, _ = sosfilt(sos, fwd[::-1], zi=zi * fwd[-1])
    return back[::-1]


@pytest.mark.parametrize("impl", sorted(FILTFILT))
@pytest.mark.parametrize("order,fs", [(2, 20.0), (2, 50.0), (1, 10.0)])
def test_filtfilt_matches_scipy(impl, order, fs):
    """Single-section filters (order 1-2, the default 2). With more sections each one is
    started at sos_step_zi times its own first input, which differs from scipy's start
    (zi times the signal's first sample) at the first samples: compared below between
    the two implementations instead."""
    x = np.cumsum(np.random.default_rng(order).normal(size=700))
    sos, zi = load._lowpass(order, 1.0, fs)
    want = _scipy_filtfilt(sos, zi, x)
    np.testing.assert_allclose(FILTFILT[impl](sos, zi, x), want, atol=1e-9)
    np.testing.assert_allclose(filtfilt_sos(sos, zi, x), want, atol=1e-9)


@pytest.mark.parametrize("impl", sorted(FILTFILT))
def test_filtfilt_passes_a_constant_and_has_no_phase_lag(impl):
    """Hand-checked responses: a constant comes out unchanged (steady-state starts), and
    a symmetric pulse stays centred where it was (zero phase)."""
    sos, zi = load._lowpass(2, 1.0, 20.0)
    np.testing.assert_allclose(FILTFILT[impl](sos, zi, np.full(300, 7.5)), 7.5, atol=1e-9)
    x = np.zeros(401)
    x[190:211] = 1.0
    y = FILTFILT[impl](sos, zi, x)
    assert int(np.argmax(y)) == 200
    np.testing.assert_allclose(y[200 - 50], y[200 + 50], atol=1e-6)


@pytest.mark.skipif(not load.available(), reason="compiled load estimator not in use")
@pytest.mark.parametrize("order", [3, 4, 5])
def test_multi_section_filters_agree_between_implementations(order):
    x = np.cumsum(np.random.default_rng(order).normal(size=500))
    sos, zi = load._lowpass(order, 1.0, 20.0)
    np.testing.assert_allclose(FILTFILT["compiled"](sos, zi, x),
                               FILTFILT["reference"](sos, zi, x), atol=1e-9)
