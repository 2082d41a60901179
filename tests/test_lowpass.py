"""The on-board Butterworth design equals scipy's; both filtfilt paths agree."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import butter, sosfilt, sosfilt_zi, sosfreqz

from agent.estimates import load
from agent.estimates.lowpass import butter_lowpass_sos, filtfilt_sos, sos_step_zi


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("wn", [0.02, 0.1, 0.45])
def test_design_matches_scipy(order, wn):
    ours = butter_lowpass_sos(order, wn)
    ref = butter(order, wn, output="sos")
    w = np.linspace(0, np.pi, 64)
    np.testing.assert_allclose(np.abs(sosfreqz(ours, w)[1]), np.abs(sosfreqz(ref, w)[1]),
                               atol=1e-10)
    np.testing.assert_allclose(sosfilt(ours, np.ones(400), zi=sos_step_zi(ours))[0],
                               np.ones(400), atol=1e-9)
    ref_zi = sosfilt_zi(ref)
    np.testing.assert_allclose(sosfilt(ref, np.ones(50), zi=ref_zi)[0], np.ones(50), atol=1e-9)


def test_compiled_and_python_filtfilt_agree():
    x = np.cumsum(np.random.default_rng(0).normal(size=700))
    sos, zi = load._lowpass(2, 1.0, 20.0)
    ours = filtfilt_sos(sos, zi, x)
    fwd, _ = sosfilt(sos, x, zi=zi * x[0])
    back, _ = sosfilt(sos, fwd[::-1], zi=zi * fwd[-1])
    np.testing.assert_allclose(ours, back[::-1], atol=1e-9)
    np.testing.assert_allclose(load._filtfilt(sos, zi, x), ours, atol=1e-9)
