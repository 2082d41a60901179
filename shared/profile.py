"""Machine profile (docs/machine-profile.md): identity, geometry, load model, identifier
settings.

Every identifier parameter is physical (seconds, degrees, metres, m/s, bar,
Hz), never a sample count, so the same defaults serve 10 Hz and 50 Hz logs
and machines of any size. A profile may override any of them in its
``[identifier]`` table.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import msgspec

from shared.errors import ProfileError
from shared.health import HealthParams
from shared.tomlfile import parse_toml
from shared.wire import HELLO_LOAD_MAX, HELLO_LOAD_MIN, LOAD_MAX

__all__ = ["HealthParams", "IdentifierParams", "LoadModel", "MachineProfile", "PUMP_MARGINS",
           "dump_profile", "load_profile", "parse_profile", "SYMBOLS"]


class IdentifierParams(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Tuning parameters of event detection and estimation, with machine-independent defaults.

    Names map to the paper's symbols as documented in docs/machine-profile.md.
    """

    #: m/s: |v| below this counts as standing still (v = 0 in rules 1-4).
    standstill_speed: float = 0.1
    #: s, epsilon of rule (1): stillness needed before a dormant event d.
    dormant_time: float = 5.0
    #: s: a sample is still when lift and tilt changed less than the tolerances over this span.
    still_window: float = 1.0
    #: deg: lift-angle change tolerated while still (a quantised sensor flickers by one step).
    still_lift_tol: float = 2.0
    #: deg: tilt-angle change tolerated while still (tilt comes in discrete levels).
    still_tilt_tol: float = 6.0
    #: deg, xi of rule (5): tilt below which the load slides out of the bucket.
    unload_tilt: float = -20.0
    #: deg: the tilt must come back above xi + this before another u (bucket shaking at dump).
    unload_rearm: float = 10.0
    #: deg, alpha of rule (6): lift-angle increase over the window.
    load_lift: float = 2.0
    #: deg, beta of rule (6): tilt-angle increase over the window.
    load_tilt: float = 8.0
    #: s, L of rule (6): window of the loading detector.
    load_window: float = 1.5
    #: rule (6) at the window start: true = the machine is in a forward leg (last non-zero
    #: v positive, so a loader stalled in the pile still counts); false = v > 0 (the paper).
    load_forward_leg: bool = True
    #: s: window of the relaxed (optional) loading detector for shaken buckets; 0 disables it.
    weak_load_window: float = 4.5
    #: m/s: a speed dip below this with the direction selector unchanged, passing below
    #: standstill_speed, may be an unseen reversal (rolling back on a slope with the
    #: forward gear selected); 0 disables it.
    reversal_dip_speed: float = 0.3
    #: m, psi of section 4.3.1: loaded distance r above which a loading cycle is long.
    long_distance: float = 30.0
    #: true: r, equation (7), starts where rule (6) first held, the bucket in the pile;
    #: false: at the first l's stamp, the start of its window (the paper).
    r_from_pile: bool = True
    #: true: with neutral selected (direction 0) v keeps the sign of the direction last
    #: selected (a machine rolling in neutral is moving); false: v = 0 in neutral (the
    #: paper: v from the selected direction).
    neutral_coasting: bool = True
    #: gamma of equation (9): relative lift-rate threshold.
    lift_rate_gamma: float = 0.65
    #: delta of equation (10): relative pump-pressure threshold.
    pressure_delta: float = 0.5
    #: Hz: cut-off of the Butterworth low-pass on the lift-angle rate.
    lift_rate_cutoff: float = 1.0
    #: order of that Butterworth filter.
    lift_rate_order: int = 2
    #: "paper" = equations (9)-(12) as published; "robust" = the median over the same
    #: samples, with the lift to dump height looked for before the window when it holds
    #: none, and the pump's load-sensing margin subtracted where the profile says the
    #: sensor reads one (``[load_model] pump_margin``); "standby" = "robust" with the
    #: margin always subtracted (the default of earlier releases).
    load_method: Literal["paper", "robust", "standby"] = "robust"
    #: s: signal history kept on board for load estimation (bounds memory).
    history: float = 300.0

    def __post_init__(self) -> None:
        positive = ("standstill_speed", "dormant_time", "still_window", "load_window",
                    "long_distance", "lift_rate_cutoff", "history")
        for name in positive:
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"identifier.{name} must be a positive number, got {v!r}")
        for name in ("lift_rate_gamma", "pressure_delta"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise ValueError(f"identifier.{name} must lie in (0, 1), got {v!r}")
        if self.weak_load_window and self.weak_load_window <= self.load_window:
            raise ValueError("identifier.weak_load_window must exceed load_window (or be 0)")
        if self.history < 240.0:
            raise ValueError(f"identifier.history must be >= 240 s (the load estimate looks "
                             f"back 180 s for the pump standby), got {self.history}")
        if not 1 <= self.lift_rate_order <= 8:
            raise ValueError(f"identifier.lift_rate_order must be 1-8, got {self.lift_rate_order}")


#: What the pressure sensor reads during a lift (``[load_model] pump_margin``):
#: "none" = the lift-cylinder pressure plus line losses, as the method assumes ("at the
#: two peaks pLs approximates p_theta"); "standby" = the pump pressure of a load-sensing
#: pump, the load pressure plus the pump's margin, which the estimator measures online
#: as the standby pressure (boom and bucket at rest) and subtracts.
PUMP_MARGINS = ("none", "standby")


#: t: a machine's rated payload (``max_load``); the collector refuses a hello outside it
MAX_LOAD_RANGE = (HELLO_LOAD_MIN, HELLO_LOAD_MAX)
#: m/rad: ``metres_per_shaft_rad``, a tyre radius (0.3 to 2 m) over a final drive ratio
#: (1, a wheel-shaft sensor, to 40)
METRES_PER_SHAFT_RAD_RANGE = (0.005, 2.5)
#: bar: a calibration point's pressure
PRESSURE_RANGE = (0.0, 1000.0)

#: degC: a ``temp_ref`` outside this range is refused (shared.signals.OIL_TEMP_RANGE)
TEMP_REF_RANGE = (-50.0, 150.0)


class LoadModel(msgspec.Struct, frozen=True, kw_only=True):
    """Equation (8): load (t) = a * p_theta (bar) + b; with a temperature term,
    load = a * (p_theta - temp_coeff * (T - temp_ref)) + b: the pressure read at the
    cycle's oil temperature T brought to the reference temperature first, T held at
    ``temp_max`` (the warmest oil calibrated) above it."""

    a: float
    b: float
    calibration: tuple[tuple[float, float], ...] = ()
    pump_margin: str = "none"
    #: how a and b were fitted in the field (``loader-agent calibrate``): date, buckets,
    #: rmse_t, loo_rmse_t, ...; empty for a static map or a maker's a and b
    fitted: tuple[tuple[str, Any], ...] = ()
    #: bar/degC: how much more the sensor reads during a lift per degree of oil above
    #: ``temp_ref`` (negative: the lift friction falls as the oil warms); None: no term
    temp_coeff: float | None = None
    #: degC: the oil temperature a and b hold at (None with temp_coeff None)
    temp_ref: float | None = None
    #: degC: the warmest oil the term was calibrated at; warmer oil is corrected as at
    #: this temperature (the friction's fall flattens as the oil warms, and a slope known
    #: to +-0.05 bar/degC is not extrapolated). None: no bound (profiles written before)
    temp_max: float | None = None

    def corrected(self, pressure: float, oil_temp: float | None = None) -> float:
        """``pressure`` (bar) brought to ``temp_ref``: unchanged without a temperature term
        or an oil temperature (None or NaN)."""
        if self.temp_coeff is None or self.temp_ref is None or oil_temp is None \
                or not math.isfinite(oil_temp):
            return pressure
        if self.temp_max is not None:
            oil_temp = min(oil_temp, self.temp_max)
        return pressure - self.temp_coeff * (oil_temp - self.temp_ref)

    def load(self, pressure: float, oil_temp: float | None = None) -> float:
        return self.a * self.corrected(pressure, oil_temp) + self.b


class MachineProfile(msgspec.Struct, frozen=True, kw_only=True):
    id: str
    model: str
    max_load: float
    metres_per_shaft_rad: float
    load_model: LoadModel
    identifier: IdentifierParams = IdentifierParams()
    health: HealthParams = HealthParams()


class _MachineTable(msgspec.Struct, kw_only=True):
    id: str
    model: str
    max_load: float
    metres_per_shaft_rad: float


class _LoadTable(msgspec.Struct, kw_only=True):
    a: float | None = None
    b: float | None = None
    calibration: list[tuple[float, float]] = []
    pump_margin: str = "none"
    temp_coeff: float | None = None
    temp_ref: float | None = None
    temp_max: float | None = None
    fitted: dict[str, str | int | float | list[float]] = {}


class _ProfileFile(msgspec.Struct, kw_only=True):
    machine: _MachineTable
    load_model: _LoadTable
    identifier: dict[str, Any] = {}
    health: dict[str, Any] = {}


def fit_affine(calibration: list[tuple[float, float]]) -> tuple[float, float]:
    """Least-squares a, b of equation (8) from [pressure bar, mass t] pairs."""
    n = len(calibration)
    if n < 2:
        raise ValueError("calibration needs at least two [bar, t] points to fit a and b")
    sx = sum(p for p, _ in calibration)
    sy = sum(m for _, m in calibration)
    sxx = sum(p * p for p, _ in calibration)
    sxy = sum(p * m for p, m in calibration)
    den = n * sxx - sx * sx
    if den == 0:
        raise ValueError("calibration pressures are all equal; a and b cannot be fitted")
    a = (n * sxy - sx * sy) / den
    return a, (sy - a * sx) / n


def _check_temp_term(lm: _LoadTable, source: str) -> None:
    if (lm.temp_coeff is None) != (lm.temp_ref is None):
        raise ProfileError(f"{source}: load_model needs both temp_coeff and temp_ref, or "
                           "neither")
    if lm.temp_coeff is not None and not math.isfinite(lm.temp_coeff):
        raise ProfileError(f"{source}: load_model.temp_coeff must be a finite number "
                           f"(bar/degC), got {lm.temp_coeff}")
    lo, hi = TEMP_REF_RANGE
    for name in ("temp_ref", "temp_max"):
        v = getattr(lm, name)
        if v is not None and not lo <= v <= hi:
            raise ProfileError(f"{source}: load_model.{name} must lie in {lo:g} to {hi:g} "
                               f"degC, got {v}")
    if lm.temp_max is not None and lm.temp_coeff is None:
        raise ProfileError(f"{source}: load_model.temp_max bounds a temperature term: give "
                           "temp_coeff and temp_ref with it, or leave it out")
    if lm.temp_max is not None and lm.temp_ref is not None and lm.temp_max < lm.temp_ref:
        raise ProfileError(f"{source}: load_model.temp_max ({lm.temp_max:g} degC) is below "
                           f"temp_ref ({lm.temp_ref:g} degC)")


def _check_machine(m: _MachineTable, source: str) -> None:
    lo, hi = MAX_LOAD_RANGE
    if not lo <= m.max_load <= hi:      # NaN fails too
        raise ProfileError(f"{source}: machine.max_load must lie in {lo:g} to {hi:g} t (the "
                           f"rated bucket payload), got {m.max_load}")
    lo, hi = METRES_PER_SHAFT_RAD_RANGE
    if not lo <= m.metres_per_shaft_rad <= hi:
        raise ProfileError(f"{source}: machine.metres_per_shaft_rad must lie in {lo:g} to "
                           f"{hi:g} m/rad (tyre radius over the final drive ratio), got "
                           f"{m.metres_per_shaft_rad}")


def _check_calibration(points: list[tuple[float, float]], source: str) -> None:
    """Every [bar, t] point finite and in range; sorted by pressure, the mass rises with
    it (a map that falls or stays flat fits a slope <= 0: every load one constant)."""
    plo, phi = PRESSURE_RANGE
    for i, (p, m) in enumerate(points):
        if not (plo <= p <= phi and 0.0 <= m <= LOAD_MAX):     # NaN fails too
            raise ProfileError(f"{source}: load_model.calibration[{i}] must be [bar, t] with "
                               f"{plo:g} to {phi:g} bar and 0 to {LOAD_MAX:g} t, got "
                               f"[{p}, {m}]")
    order = sorted(range(len(points)), key=lambda i: points[i])
    for i, j in zip(order, order[1:], strict=False):
        if not (points[j][0] > points[i][0] and points[j][1] > points[i][1]):
            raise ProfileError(
                f"{source}: load_model.calibration[{j}] {list(points[j])} does not follow "
                f"calibration[{i}] {list(points[i])}: the mass must rise with the pressure "
                "(one mass per pressure)")


def _load_map(lm: _LoadTable, source: str) -> tuple[float, float]:
    """a (t/bar) and b (t) of equation (8): given, or fitted to the calibration."""
    _check_calibration(lm.calibration, source)
    a, b = lm.a, lm.b
    if a is None or b is None:
        if (a is None) != (b is None):
            raise ProfileError(f"{source}: load_model needs both a and b, or neither")
        try:
            a, b = fit_affine(lm.calibration)
        except ValueError as e:
            raise ProfileError(f"{source}: load_model: {e}") from None
    if not (a > 0 and math.isfinite(a)):
        raise ProfileError(f"{source}: load_model.a must be a positive number of t/bar (the "
                           f"load rises with the pressure), got {a}")
    if not math.isfinite(b):
        raise ProfileError(f"{source}: load_model.b must be a finite number of t, got {b}")
    return a, b


def parse_profile(data: dict[str, Any], source: str = "<profile>") -> MachineProfile:
    """Validate a decoded TOML document; errors name the file and the key."""
    try:
        raw = msgspec.convert(data, _ProfileFile)
    except msgspec.ValidationError as e:
        raise ProfileError(f"{source}: {e}") from None
    m = raw.machine
    _check_machine(m, source)
    lm = raw.load_model
    if lm.pump_margin not in PUMP_MARGINS:
        raise ProfileError(f"{source}: load_model.pump_margin must be one of "
                           f"{', '.join(PUMP_MARGINS)}, got {lm.pump_margin!r}")
    _check_temp_term(lm, source)
    a, b = _load_map(lm, source)
    try:
        ident = msgspec.convert(_by_names(raw.identifier, source), IdentifierParams)
    except (msgspec.ValidationError, ValueError) as e:
        msg = str(e).replace("$.", "identifier.")
        raise ProfileError(f"{source}: [identifier] {msg}") from None
    try:
        health = msgspec.convert(raw.health, HealthParams)
    except (msgspec.ValidationError, ValueError) as e:
        msg = str(e).replace("$.", "health.")
        raise ProfileError(f"{source}: [health] {msg}") from None
    return MachineProfile(
        id=m.id, model=m.model, max_load=m.max_load,
        metres_per_shaft_rad=m.metres_per_shaft_rad,
        load_model=LoadModel(a=a, b=b, calibration=tuple(lm.calibration),
                             pump_margin=lm.pump_margin, fitted=tuple(lm.fitted.items()),
                             temp_coeff=lm.temp_coeff, temp_ref=lm.temp_ref,
                             temp_max=lm.temp_max),
        identifier=ident, health=health,
    )


def load_profile(path: str | Path) -> MachineProfile:
    """Read and validate a machine-profile TOML file."""
    p = Path(path)
    try:
        text = p.read_bytes()
    except OSError as e:
        raise ProfileError(f"{p}: cannot read machine profile: {e.strerror}") from None
    try:
        decoded = text.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ProfileError(f"{p}: not valid TOML: {e}") from None
    return parse_profile(parse_toml(decoded, str(p), ProfileError), str(p))


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        if not math.isfinite(v):
            raise ValueError(f"{v} cannot be written to a profile")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"{v!r} cannot be written to a profile")


#: the paper's symbols for the identifier's parameters, accepted as [identifier] keys
#: (same units: s, deg, m)
SYMBOLS = {"epsilon": "dormant_time", "xi": "unload_tilt", "alpha": "load_lift",
           "beta": "load_tilt", "L": "load_window", "gamma": "lift_rate_gamma",
           "delta": "pressure_delta", "psi": "long_distance"}


def _by_names(table: dict[str, Any], source: str) -> dict[str, Any]:
    """The [identifier] table with the paper's symbols (SYMBOLS) put as the names."""
    out = dict(table)
    for sym, name in SYMBOLS.items():
        if sym in out:
            if name in out:
                raise ProfileError(f"{source}: [identifier] gives both {sym} and {name} "
                                   "(the same parameter)")
            out[name] = out.pop(sym)
    return out


def dump_profile(p: MachineProfile, identifier: dict[str, Any] | None = None) -> str:
    """The profile as TOML (what ``parse_profile`` reads back to the same profile);
    ``identifier``: the [identifier] overrides to write (default: those that differ
    from the defaults)."""
    if identifier is None:
        base = IdentifierParams()
        identifier = {f: getattr(p.identifier, f) for f in p.identifier.__struct_fields__
                      if getattr(p.identifier, f) != getattr(base, f)}
    m = p.load_model
    out = ["[machine]", f"id = {_toml_value(p.id)}", f"model = {_toml_value(p.model)}",
           f"max_load = {_toml_value(p.max_load)}",
           f"metres_per_shaft_rad = {_toml_value(p.metres_per_shaft_rad)}", "",
           "[load_model]", f"a = {_toml_value(m.a)}", f"b = {_toml_value(m.b)}"]
    if m.calibration:
        out.append(f"calibration = {_toml_value([list(c) for c in m.calibration])}")
    if m.pump_margin != "none":
        out.append(f"pump_margin = {_toml_value(m.pump_margin)}")
    if m.temp_coeff is not None and m.temp_ref is not None:
        out += [f"temp_coeff = {_toml_value(m.temp_coeff)}",
                f"temp_ref = {_toml_value(m.temp_ref)}"]
        if m.temp_max is not None:
            out.append(f"temp_max = {_toml_value(m.temp_max)}")
    if m.fitted:
        out += ["", "[load_model.fitted]"] + [f"{k} = {_toml_value(v)}" for k, v in m.fitted]
    if identifier:
        out += ["", "[identifier]"] + [f"{k} = {_toml_value(v)}" for k, v in identifier.items()]
    hb = HealthParams()
    health = {f: getattr(p.health, f) for f in p.health.__struct_fields__
              if getattr(p.health, f) != getattr(hb, f)}
    if health:
        out += ["", "[health]"] + [f"{k} = {_toml_value(v)}" for k, v in health.items()]
    return "\n".join(out) + "\n"
