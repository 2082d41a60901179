"""A health finding, the fault words, the signals judged, and a window's reduction."""

from __future__ import annotations

import math

import msgspec

__all__ = ["FAULTS", "Finding", "JUDGED", "RESTS_ON", "unit_hint"]

#: the log columns the rules judge
JUDGED = ("lift_angle", "tilt_angle", "ls_pressure", "fuel_rate", "shaft_speed")
#: the fault words of a finding (docs/health.md)
FAULTS = ("flat", "range", "gear", "spike", "dropout", "sign")
#: which estimate of a cycle rests on which signals: a cycle overlapping a finding on
#: one of them has that estimate null
RESTS_ON = {"load": ("ls_pressure", "lift_angle"), "distance": ("shaft_speed", "direction")}


#: a window is out of bounds when more than this share of its readings are (a single
#: spike is not: that is the spike rule's)
OUT_SHARE = 0.2

#: s: a fill's direction is the one the machine last moved in, at most this long before
FILL_MOVED = 10.0

ANGLES = ("lift_angle", "tilt_angle")
SPIKED = ("lift_angle", "tilt_angle", "shaft_speed")
KEYS = {"lift_angle": "lift", "tilt_angle": "tilt", "ls_pressure": "pressure",
        "fuel_rate": "fuel", "shaft_speed": "speed"}
UNITS = {"lift_angle": "deg", "tilt_angle": "deg", "ls_pressure": "bar", "fuel_rate": "l/h",
         "shaft_speed": "m/s"}


class Finding(msgspec.Struct, kw_only=True):
    """One finding (a line of ``identify --health``): ``signal`` a log column, ``fault``
    one of FAULTS, ``start`` s (the log's t) since when, ``end`` s when it cleared (None:
    open), ``detail`` the evidence in words."""

    signal: str
    fault: str
    start: float
    end: float | None
    detail: str


class Win:
    """One window's reduction (only sums, counts, minima and maxima: parts merge)."""

    __slots__ = ("k", "t0", "t1", "n", "nan", "lo", "hi", "out", "jumps", "fuel_sum",
                 "moving", "fast", "fills")

    def __init__(self, k: int) -> None:
        self.k = k
        self.t0 = math.inf
        self.t1 = -math.inf
        self.n = 0
        self.nan = dict.fromkeys(JUDGED, 0)
        self.lo = dict.fromkeys(JUDGED, math.inf)
        self.hi = dict.fromkeys(JUDGED, -math.inf)
        self.out = dict.fromkeys(JUDGED, 0)
        self.jumps = dict.fromkeys(SPIKED, 0)
        self.fuel_sum = 0.0
        self.moving = 0          # samples moving (speed above speed_move)
        self.fast = 0            # of them, faster than their gear allows
        self.fills: list[tuple[float, int]] = []   # (t, direction) of each fill


class Track:
    """A signal's span since its last healthy one (flat and range)."""

    __slots__ = ("lo", "hi", "work", "since", "wlo", "whi")

    def __init__(self) -> None:
        self.lo, self.hi, self.work, self.since = math.inf, -math.inf, 0.0, math.nan
        self.wlo, self.whi = math.inf, -math.inf     # over the windows of work only


def unit_hint(s: str, lo: float, hi: float) -> str:
    """A guess at the wrong unit from the values read."""
    top = max(abs(lo), abs(hi))
    if s in ANGLES and top <= 1.7:
        return "; in radians, not degrees?"
    if s == "ls_pressure" and top <= 40.0:
        return "; in MPa, not bar?"
    if s == "ls_pressure" and top > 600.0:
        return "; in psi or kPa, not bar?"
    if s == "fuel_rate" and top <= 0.1:
        return "; in l/s, not l/h?"
    if s == "shaft_speed" and top > 15.0:
        return "; in rpm, not rad/s?"
    return ""
