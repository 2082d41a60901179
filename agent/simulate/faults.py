"""Sensor and mapping faults put into a simulated log, with their ground truth.

Each fault is what a real sensor, connector or CAN mapping does (docs/health.md): it
starts at ``at`` s of the log and lasts to its end. :data:`FAULTS` says which finding
(signal, fault word) agent/health.py must raise for it; ``simulate --fault`` writes it
into the truth file as ``{"kind": "fault", "fault": NAME, "start": s, "end": null,
"expect": [[signal, fault], ...]}`` (start in s from the log's first sample).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["FAULTS", "apply_fault", "parse_fault"]

Cols = dict[str, np.ndarray]


def _stuck(col: str) -> Callable[[Cols, np.ndarray, np.random.Generator], None]:
    def f(c: Cols, m: np.ndarray, rng: np.random.Generator) -> None:
        x = c[col]
        i = int(np.flatnonzero(m)[0])
        v = x[i] if np.isfinite(x[i]) else float(np.nanmedian(x))
        c[col] = np.where(m, v, x)            # stuck at the reading it had
    return f


def _zero(col: str) -> Callable[[Cols, np.ndarray, np.random.Generator], None]:
    def f(c: Cols, m: np.ndarray, rng: np.random.Generator) -> None:
        c[col] = np.where(m, 0.0, c[col])     # a loose connector: the channel reads 0
    return f


def _scale(cols: tuple[str, ...], k: float) -> Callable[[Cols, np.ndarray, np.random.Generator],
                                                        None]:
    def f(c: Cols, m: np.ndarray, rng: np.random.Generator) -> None:
        for col in cols:                      # a wrong unit or DBC scale
            c[col] = np.where(m, c[col] * k, c[col])
    return f


def _invert(c: Cols, m: np.ndarray, rng: np.random.Generator) -> None:
    c["direction"] = np.where(m, -c["direction"], c["direction"])


def _spikes(col: str, value: float) -> Callable[[Cols, np.ndarray, np.random.Generator], None]:
    def f(c: Cols, m: np.ndarray, rng: np.random.Generator) -> None:
        # an intermittent contact: single readings at full scale, about one a minute
        t = c["t"]
        idx = np.flatnonzero(m)
        times = np.cumsum(rng.exponential(60.0, size=int((t[-1] - t[0]) / 20) + 4))
        hits = np.unique(np.searchsorted(t[idx], t[idx[0]] + times))
        hits = idx[hits[hits < len(idx)]]
        x = c[col].copy()
        x[hits] = value
        c[col] = x
    return f


def _dropout(col: str, share: float) -> Callable[[Cols, np.ndarray, np.random.Generator], None]:
    def f(c: Cols, m: np.ndarray, rng: np.random.Generator) -> None:
        x = c[col].astype(float).copy()
        x[m & (rng.random(len(x)) < share)] = np.nan
        c[col] = x
    return f


#: name -> (what it does, the findings expected: (signal, fault) pairs, any one of which
#: flags it)
FAULTS: dict[str, tuple[Callable[[Cols, np.ndarray, np.random.Generator], None],
                        tuple[tuple[str, str], ...]]] = {
    "lift_stuck": (_stuck("lift_angle"), (("lift_angle", "flat"),)),
    "tilt_stuck": (_stuck("tilt_angle"), (("tilt_angle", "flat"),)),
    "pressure_zero": (_zero("ls_pressure"), (("ls_pressure", "flat"),)),
    "pressure_mpa": (_scale(("ls_pressure",), 0.1), (("ls_pressure", "range"),)),
    "pressure_psi": (_scale(("ls_pressure",), 14.5038), (("ls_pressure", "range"),)),
    "angles_rad": (_scale(("lift_angle", "tilt_angle"), np.pi / 180),
                   (("lift_angle", "range"), ("tilt_angle", "range"))),
    "fuel_lps": (_scale(("fuel_rate",), 1 / 3600), (("fuel_rate", "range"),)),
    "fuel_stuck": (_stuck("fuel_rate"), (("fuel_rate", "flat"),)),
    "speed_zero": (_zero("shaft_speed"), (("shaft_speed", "flat"),)),
    "speed_rpm": (_scale(("shaft_speed",), 60 / (2 * np.pi)),
                  (("shaft_speed", "range"), ("shaft_speed", "gear"))),
    "direction_inverted": (_invert, (("direction", "sign"),)),
    "lift_spikes": (_spikes("lift_angle", 90.0), (("lift_angle", "spike"),)),
    "tilt_spikes": (_spikes("tilt_angle", -90.0), (("tilt_angle", "spike"),)),
    "pressure_dropout": (_dropout("ls_pressure", 0.5), (("ls_pressure", "dropout"),)),
}


def parse_fault(text: str, duration: float) -> tuple[str, float]:
    """``NAME[@SECONDS]`` -> (name, start s); without @, a third into the log."""
    name, _, at = text.partition("@")
    if name not in FAULTS:
        raise ValueError(f"--fault {text!r}: unknown fault {name!r} (one of "
                         f"{', '.join(FAULTS)})")
    if not at:
        return name, duration / 3
    try:
        start = float(at)
    except ValueError:
        raise ValueError(f"--fault {text!r}: {at!r} is not seconds") from None
    if not 0.0 <= start < duration:
        raise ValueError(f"--fault {text!r}: the start must lie in 0-{duration:g} s")
    return name, start


def apply_fault(cols: Cols, name: str, start: float, seed: int = 0) -> dict[str, object]:
    """Put fault ``name`` into the log's columns from ``start`` s on (in place); returns
    its truth record."""
    fn, expect = FAULTS[name]
    t = cols["t"]
    m = t >= t[0] + start
    if m.any():
        fn(cols, m, np.random.default_rng([seed, 24]))
    return {"kind": "fault", "fault": name, "start": round(float(start), 3), "end": None,
            "expect": [list(e) for e in expect]}
