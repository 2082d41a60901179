"""The machine profile's ``[health]`` table: the thresholds of the sensor-health rules
(agent/health/, docs/health.md, docs/machine-profile.md)."""

from __future__ import annotations

import math

import msgspec

__all__ = ["HealthParams"]


class HealthParams(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Thresholds of the sensor-health rules (agent/health.py, docs/health.md), with
    defaults that suit any wheel loader: physical units, never sample counts."""

    #: s: the health rules judge the log in windows of this length, aligned on t
    window: float = 10.0
    #: l/h: a window's mean fuel rate must exceed this for the engine to be working ...
    fuel_work: float = 2.0
    #: ... and this times the idle (the lowest window mean of the engine running, above
    #: ``fuel_work``/4, seen so far): a big loader idles at 6 l/h, a small one works at 5
    idle_factor: float = 1.25
    #: l/h: no loader idles above this: the idle taken is at most this (a log that
    #: starts at work, never idling)
    idle_max: float = 8.0
    #: how many of the other signals must move in a window for it to count as work
    work_signals: int = 2
    #: what a signal's range over one window must exceed to count as moving (showing work)
    lift_move: float = 3.0      # deg
    tilt_move: float = 6.0      # deg
    pressure_move: float = 30.0  # bar
    speed_move: float = 0.5     # m/s (the shaft speed times metres_per_shaft_rad)
    #: s of work (windows judged as work) a signal may span less than its ``*_span``
    #: before a ``flat`` or ``range`` finding
    work_time: float = 150.0
    #: what a healthy signal spans (max - min) within ``work_time`` s of work
    lift_span: float = 15.0     # deg
    tilt_span: float = 20.0     # deg
    pressure_span: float = 60.0  # bar
    fuel_span: float = 4.0      # l/h
    speed_span: float = 1.0     # m/s
    #: a span below this share of ``*_span`` is ``flat`` (stuck, dead); above, ``range``
    #: (the signal moves, but too little: a wrong unit or scale)
    flat_share: float = 0.05
    #: physical bounds: a reading outside is ``range`` once most samples of
    #: ``out_windows`` consecutive windows are
    angle_max: float = 100.0    # deg, |lift_angle| and |tilt_angle|
    pressure_min: float = -5.0  # bar
    pressure_max: float = 600.0  # bar
    fuel_max: float = 400.0     # l/h
    speed_max: float = 15.0     # m/s, in any gear
    out_windows: int = 3
    #: m/s: the top speed of gears 1, 2, 3, 4 (and above: the last); a machine faster
    #: than its gear allows in ``out_windows`` windows is a ``gear`` finding on shaft_speed
    gear_speed: tuple[float, ...] = (4.5, 8.0, 12.0, 15.0)
    #: the fastest a sensor's reading can truly move (per s), plus one step of its
    #: resolution: a jump above ``rate * dt + step`` between two samples is a spike
    lift_rate: float = 40.0     # deg/s
    lift_step: float = 3.0      # deg
    tilt_rate: float = 150.0    # deg/s
    tilt_step: float = 10.0     # deg
    speed_rate: float = 6.0     # m/s^2
    speed_step: float = 1.0     # m/s
    #: this many jumps within ``spike_time`` s is a ``spike`` finding
    spikes: int = 3
    spike_time: float = 300.0
    #: a share of NaN readings above this over ``dropout_time`` s is a ``dropout``
    dropout_share: float = 0.2
    dropout_time: float = 300.0
    #: deg: a fill is the bucket rolled back across ``fill_tilt`` with the boom low
    #: (lift below ``fill_lift``), the direction last moving taken as the fill's
    fill_tilt: float = 20.0
    fill_lift: float = -10.0
    #: of the last ``fills`` fills, a share above ``reverse_share`` made while reversing
    #: is a ``sign`` finding on direction (the loader fills driving into the pile)
    fills: int = 4
    reverse_share: float = 0.7

    def __post_init__(self) -> None:
        for name in self.__struct_fields__:
            v = getattr(self, name)
            if name == "gear_speed":
                if not v or not all(x > 0 and math.isfinite(x) for x in v):
                    raise ValueError(f"health.gear_speed must be positive speeds, got {v!r}")
            elif name in ("pressure_min", "fill_lift"):
                if not math.isfinite(v):
                    raise ValueError(f"health.{name} must be a finite number, got {v!r}")
            elif not (v > 0 and math.isfinite(v)):
                raise ValueError(f"health.{name} must be a positive number, got {v!r}")
        if self.idle_factor < 1.0:
            raise ValueError(f"health.idle_factor must be >= 1, got {self.idle_factor!r}")
        for name in ("flat_share", "dropout_share", "reverse_share"):
            if not getattr(self, name) < 1.0:
                raise ValueError(f"health.{name} must lie in (0, 1), got {getattr(self, name)!r}")
        if self.work_time < 2 * self.window:
            raise ValueError("health.work_time must be at least two windows")

