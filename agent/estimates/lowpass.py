"""Butterworth low-pass design and zero-phase filtering without scipy on board.

scipy.signal alone costs about 75 MB of resident memory, more than the whole agent may
use; the design is a few lines (analog prototype poles, prewarped bilinear transform)
and is checked against scipy.signal.butter in the tests.
"""

from __future__ import annotations

import numpy as np

__all__ = ["butter_lowpass_sos", "sos_step_zi", "filtfilt_sos"]


def butter_lowpass_sos(order: int, wn: float) -> np.ndarray:
    """Digital Butterworth low-pass as second-order sections, shape (n_sections, 6).

    ``wn`` is the cut-off as a fraction of the Nyquist frequency (0 < wn < 1)."""
    if not 0 < wn < 1:
        raise ValueError(f"cut-off must lie in (0, 1) of Nyquist, got {wn}")
    fs = 2.0
    warped = 2 * fs * np.tan(np.pi * wn / fs)
    k = np.arange(1, order + 1)
    p = warped * np.exp(1j * np.pi * (2 * k + order - 1) / (2 * order))   # left half-plane
    zp = (2 * fs + p) / (2 * fs - p)
    gain = float(np.real(np.prod(-p) / np.prod(2 * fs - p)))
    sections = []
    upper = sorted([z for z in zp if z.imag > 1e-12], key=lambda z: abs(z))
    real = [z.real for z in zp if abs(z.imag) <= 1e-12]
    for z in real:
        sections.append([1.0, 1.0, 0.0, 1.0, -z, 0.0])
    for z in upper:
        sections.append([1.0, 2.0, 1.0, 1.0, -2 * z.real, abs(z) ** 2])
    sos = np.array(sections, dtype=np.float64)
    sos[0, :3] *= gain
    return sos


def sos_step_zi(sos: np.ndarray) -> np.ndarray:
    """Initial state (n_sections, 2) of the transposed direct form II that gives the
    steady-state response to a unit step (as scipy.signal.sosfilt_zi)."""
    zi = np.zeros((sos.shape[0], 2))
    scale = 1.0
    for i, (b0, b1, b2, a0, a1, a2) in enumerate(sos):
        b0, b1, b2, a1, a2 = b0 / a0, b1 / a0, b2 / a0, a1 / a0, a2 / a0
        g = (b0 + b1 + b2) / (1 + a1 + a2)          # DC gain of the section
        z2 = b2 - a2 * g
        z1 = b1 - a1 * g + z2
        zi[i] = (scale * z1, scale * z2)
        scale *= g
    return zi


def _pass(sos: np.ndarray, zi: np.ndarray, x: np.ndarray) -> np.ndarray:
    y = x.astype(np.float64).copy()
    for (b0, b1, b2, a0, a1, a2), (s1, s2) in zip(sos, zi, strict=True):
        b0, b1, b2, a1, a2 = b0 / a0, b1 / a0, b2 / a0, a1 / a0, a2 / a0
        z1, z2 = s1 * y[0], s2 * y[0]
        out = np.empty_like(y)
        for i, xi in enumerate(y.tolist()):
            yi = b0 * xi + z1
            z1 = b1 * xi - a1 * yi + z2
            z2 = b2 * xi - a2 * yi
            out[i] = yi
        y = out
    return y


def filtfilt_sos(sos: np.ndarray, zi: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Zero-phase filtering: forward, then backward, each started in steady state.
    Pure numpy/Python; the compiled extension does the same much faster."""
    fwd = _pass(sos, zi, x)
    return _pass(sos, zi, fwd[::-1])[::-1]
