"""Field calibration of the load model from buckets of known weight.

The operator runs normal loading cycles with buckets weighed on a scale and notes each
one's span and load. Each weighed bucket is paired with the loading cycle its span
covers most; equation (8), load = a * p + b, is then fitted by least squares to the
identifier's own pressure estimate p of those cycles (so whatever the production
sensor reads during a dynamic lift - line losses, friction, a pump margin - is in the
fit), and checked with leave-one-out residuals so that 10-12 buckets cannot overfit.

Where the log has the oil temperature and the buckets' span at least MIN_TEMP_SPAN of
it (a calibration during a warm-up), a third term is fitted as well, linear in the oil
temperature T: load = a * p + b + c * (T - T_ref), T_ref the buckets' mean; it is kept
only when it lowers the leave-one-out RMSE (else a and b alone, as without the
column), and written as the pressure it stands for, temp_coeff = -c / a bar/degC, with
temp_max, the warmest bucket's oil temperature: warmer oil is corrected as at temp_max,
the slope not extrapolated beyond the temperatures it was fitted on.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from shared.errors import UsageError

if TYPE_CHECKING:
    from agent.identifier import Cycle

__all__ = ["Bucket", "Fit", "read_known", "pair", "fit", "PARAMS", "MIN_SPAN", "COVER",
           "MIN_TEMP_SPAN"]

#: parameters of the fitted model (a, b); at least PARAMS + 2 buckets are needed
PARAMS = 2
#: the weighed loads must span at least this share of max_load (a fit over a narrow
#: range extrapolates badly to the rest)
MIN_SPAN = 0.4
#: degC: the buckets' oil temperatures must span at least this for the temperature term
#: (docs/calibration.md: below it the fitted slope scatters so much between runs that the
#: term, though it lowers the leave-one-out RMSE, reads working-temperature logs worse)
MIN_TEMP_SPAN = 25.0
#: a span "covers" a cycle when it holds at least this share of the cycle's duration
COVER = 0.5
#: a bucket is an outlier when its leave-one-out residual exceeds this many robust
#: standard deviations of all of them, and OUTLIER_FLOOR of max_load
OUTLIER_SD = 4.0
OUTLIER_FLOOR = 0.08
#: a fitted temperature term is warned of when the weighed loads and the buckets' oil
#: temperatures correlate beyond this (docs/calibration.md: heavy buckets weighed cold
#: and light ones warm, -0.78, put the scale's noise into the slope; runs at -0.33 to
#: +0.12 did not)
CONFOUNDED = 0.6


@dataclass(frozen=True)
class Bucket:
    line: int          # line in the KNOWN file
    start: float
    end: float
    load: float        # t, weighed

    def name(self) -> str:
        return f"line {self.line} ({self.start:g}-{self.end:g} s)"


@dataclass(frozen=True)
class Fit:
    a: float
    b: float
    pressure: np.ndarray     # bar, per bucket
    weighed: np.ndarray      # t
    fitted: np.ndarray       # t
    loo: np.ndarray          # t, leave-one-out residual (weighed - predicted without it)
    #: degC per bucket (NaN: not known)
    temps: np.ndarray | None = None
    #: the temperature term (bar/degC, degC, degC), fitted or kept; None, None: none
    temp_coeff: float | None = None
    temp_ref: float | None = None
    #: the warmest bucket's oil temperature, above which the term is held (fitted), or
    #: the profile's (kept; None: unbounded)
    temp_max: float | None = None
    #: t, the leave-one-out RMSE of a and b alone (the term's comparison)
    loo_ab: float | None = None
    #: one line on the temperature term: fitted, kept, or why not
    note: str = ""
    #: a warning on how the buckets were weighed ("" when none)
    warning: str = ""

    @property
    def rmse(self) -> float:
        return float(np.sqrt(np.mean((self.weighed - self.fitted) ** 2)))

    @property
    def loo_rmse(self) -> float:
        return float(np.sqrt(np.mean(self.loo ** 2)))


def read_known(path: str | Path) -> list[Bucket]:
    """The KNOWN CSV (start, end, load); errors name the file, line and column."""
    p = Path(path)
    try:
        fh = p.open(newline="", encoding="utf-8")
    except OSError as e:
        raise UsageError(f"{p}: cannot read: {e.strerror}") from None
    out = []
    with fh:
        rows = csv.DictReader(fh)
        missing = {"start", "end", "load"} - set(rows.fieldnames or [])
        if missing:
            raise UsageError(f"{p}: missing column(s) {', '.join(sorted(missing))} "
                             "(expected start, end, load)")
        for row in rows:
            line = rows.line_num
            vals = {}
            for col in ("start", "end", "load"):
                try:
                    vals[col] = float(row[col])
                except (TypeError, ValueError):
                    raise UsageError(f"{p}: line {line}, column {col}: {row[col]!r} is not "
                                     "a number") from None
                if not math.isfinite(vals[col]):
                    raise UsageError(f"{p}: line {line}, column {col}: not finite")
            if vals["end"] <= vals["start"]:
                raise UsageError(f"{p}: line {line}: end {vals['end']:g} is not after start "
                                 f"{vals['start']:g}")
            if vals["load"] < 0:
                raise UsageError(f"{p}: line {line}: negative load {vals['load']:g}")
            out.append(Bucket(line, vals["start"], vals["end"], vals["load"]))
    if not out:
        raise UsageError(f"{p}: no buckets")
    return out


def pair(buckets: list[Bucket], cycles: list[Cycle]) -> list[Cycle]:
    """For each bucket, the loading cycle its span covers most (at least COVER of the
    cycle's duration). A span covering none, or two, is an error naming the span; so is
    a cycle claimed by two spans."""
    loading = [c for c in cycles if c.kind.endswith("loading")]
    out: list[Cycle] = []
    owner: dict[int, Bucket] = {}              # id of a cycle -> the bucket claiming it
    for bk in buckets:
        cover: list[tuple[float, Cycle]] = []
        for c in loading:
            dur = max(c.end - c.start, 1e-9)
            share = max(0.0, min(bk.end, c.end) - max(bk.start, c.start)) / dur
            if share >= COVER:
                cover.append((share, c))
        if not cover:
            raise UsageError(f"{bk.name()}: no identified loading cycle in this span")
        if len(cover) > 1:
            raise UsageError(f"{bk.name()}: covers two loading cycles "
                             f"({cover[0][1].start:g} s and {cover[1][1].start:g} s): one "
                             "weighed bucket needs one cycle")
        c = cover[0][1]
        if id(c) in owner:
            raise UsageError(f"{bk.name()} and {owner[id(c)].name()} cover the same "
                             f"loading cycle ({c.start:g} s)")
        if c.pressure is None and getattr(c, "suspect", None):
            raise UsageError(f"{bk.name()}: its cycle ({c.start:g} s) has no pressure "
                             f"estimate: {', '.join(c.suspect)} under a sensor-health "
                             "finding (docs/health.md); fix the sensor and log again")
        if c.pressure is None:
            raise UsageError(f"{bk.name()}: its cycle ({c.start:g} s) has no pressure "
                             "estimate (no lift to dump height seen)")
        owner[id(c)] = bk
        out.append(c)
    return out


def _affine(p: np.ndarray, m: np.ndarray) -> tuple[float, float]:
    a, b = np.polyfit(p, m, 1)
    return float(a), float(b)


def _with_temp(p: np.ndarray, dt: np.ndarray, m: np.ndarray) -> tuple[float, float, float]:
    """Least-squares a, b, c of load = a * p + b + c * dt."""
    x = np.column_stack((p, np.ones_like(p), dt))
    (a, b, c), *_ = np.linalg.lstsq(x, m, rcond=None)
    return float(a), float(b), float(c)


def _loo(p: np.ndarray, m: np.ndarray, dt: np.ndarray | None) -> np.ndarray:
    """Leave-one-out residuals of the affine model (``dt`` None) or the one with the term."""
    out = np.empty_like(m)
    for i in range(m.shape[0]):
        keep = np.arange(m.shape[0]) != i
        if dt is None:
            ai, bi = _affine(p[keep], m[keep])
            out[i] = m[i] - (ai * p[i] + bi)
        else:
            ai, bi, ci = _with_temp(p[keep], dt[keep], m[keep])
            out[i] = m[i] - (ai * p[i] + bi + ci * dt[i])
    return out


def _temps(cycles: list) -> np.ndarray:
    return np.array([np.nan if getattr(c, "oil_temp", None) is None else c.oil_temp
                     for c in cycles], dtype=float)


def _why_not(temps: np.ndarray, n: int) -> str | None:
    """Why the temperature term cannot be fitted to these buckets, or None."""
    if np.isnan(temps).all():
        return "the log has no oil temperature"
    if np.isnan(temps).any():
        return f"{int(np.isnan(temps).sum())} bucket(s) without an oil temperature"
    if np.ptp(temps) < MIN_TEMP_SPAN:
        return (f"the buckets' oil temperature spans {np.ptp(temps):.0f} C "
                f"({temps.min():.0f}-{temps.max():.0f} C), less than {MIN_TEMP_SPAN:.0f} C")
    if n < PARAMS + 3:
        return f"{n} buckets are too few for a third parameter"
    return None


def _check_outlier(buckets: list[Bucket], m: np.ndarray, loo: np.ndarray,
                   max_load: float) -> None:
    spread = 1.4826 * float(np.median(np.abs(loo - np.median(loo))))
    limit = max(OUTLIER_SD * spread, OUTLIER_FLOOR * max_load)
    worst = int(np.argmax(np.abs(loo)))
    if abs(loo[worst]) > limit:
        raise UsageError(f"{buckets[worst].name()}: weighed {m[worst]:.2f} t but the other "
                         f"buckets predict {m[worst] - loo[worst]:.2f} t (an outlier: a "
                         "wrong note, or a bucket spilled?); correct or remove it")


def _check_buckets(buckets: list[Bucket], m: np.ndarray, p: np.ndarray,
                   max_load: float) -> None:
    if len(buckets) < PARAMS + 2:
        raise UsageError(f"{len(buckets)} weighed buckets: the load model has {PARAMS} "
                         f"parameters and needs at least {PARAMS + 2}")
    if np.ptp(m) < MIN_SPAN * max_load:
        raise UsageError(f"the weighed loads span {np.ptp(m):.2f} t, less than "
                         f"{MIN_SPAN:.0%} of max_load ({MIN_SPAN * max_load:.2f} t): weigh "
                         "part-filled buckets too")
    if np.ptp(p) <= 0:
        raise UsageError("every paired cycle has the same pressure estimate: no fit")


def _confounded(m: np.ndarray, temps: np.ndarray) -> str:
    """A warning when the loads and the oil temperatures of the buckets go together, so
    that the temperature term's slope cannot be told from the load's."""
    r = float(np.corrcoef(m, temps)[0, 1])
    if not abs(r) > CONFOUNDED:
        return ""
    return (f"warning: the heavier buckets were weighed in {'colder' if r < 0 else 'warmer'}"
            f" oil than the lighter ones (correlation of load and oil temperature {r:+.2f}),"
            " so the scale's noise goes into the temperature term: weigh full and "
            "part-filled buckets both early and late in the warm-up")


def _held(temps: np.ndarray, temp_max: float | None) -> np.ndarray:
    """The oil temperatures the term corrects with: above ``temp_max`` (None: no bound)
    as at it (shared.profile.LoadModel.corrected)."""
    return temps if temp_max is None else np.minimum(temps, temp_max)


def fit(buckets: list[Bucket], cycles: list, max_load: float,
        keep: tuple[float, float] | None = None, keep_max: float | None = None) -> Fit:
    """Fit load = a * p + b to the paired cycles' pressure estimates, with the temperature
    term where the buckets' oil temperatures allow it and it lowers the leave-one-out
    RMSE; errors for too few buckets, too narrow a load range, or an outlier (naming its
    span). ``keep``: the profile's temperature term (temp_coeff, temp_ref), with
    ``keep_max`` its temp_max, kept (and applied to the pressures) when no term is
    fitted."""
    m = np.array([bk.load for bk in buckets])
    p = np.array([c.pressure for c in cycles], dtype=float)
    _check_buckets(buckets, m, p, max_load)
    temps = _temps(cycles)
    why = _why_not(temps, len(buckets))
    coeff, ref = keep if keep is not None else (None, None)
    pk = p if keep is None else np.where(np.isnan(temps), p,
                                         p - keep[0] * (_held(temps, keep_max) - keep[1]))
    loo_ab = _loo(pk, m, None)
    rmse_ab = float(np.sqrt(np.mean(loo_ab ** 2)))
    if why is None:
        t_ref = round(float(temps.mean()), 1)
        loo_t = _loo(p, m, temps - t_ref)
        rmse_t = float(np.sqrt(np.mean(loo_t ** 2)))
        a, b, c = _with_temp(p, temps - t_ref, m)
        if rmse_t < rmse_ab and a > 0:
            _check_outlier(buckets, m, loo_t, max_load)
            t_max = round(float(temps.max()), 1)
            note = (f"oil temperature {temps.min():.0f}-{temps.max():.0f} C: temperature "
                    f"term fitted, {-c / a:+.3f} bar/degC at {t_ref:g} C, held above "
                    f"{t_max:g} C (leave-one-out {rmse_t:.3f} t, {rmse_ab:.3f} t without it)")
            return Fit(a, b, p, m, a * p + b + c * (temps - t_ref), loo_t, temps, -c / a,
                       t_ref, t_max, rmse_ab, note, _confounded(m, temps))
        why = (f"the temperature term does not lower the leave-one-out RMSE ({rmse_t:.3f} t "
               f"against {rmse_ab:.3f} t)")
    _check_outlier(buckets, m, loo_ab, max_load)
    a, b = _affine(pk, m)
    kept = (f"; kept the profile's temp_coeff {coeff:+.3f} bar/degC at {ref:g} C"
            if coeff is not None else "")
    return Fit(a, b, p, m, a * pk + b, loo_ab, temps, coeff, ref,
               None if keep is None else keep_max, rmse_ab,
               f"a and b fitted without a temperature term: {why}{kept}")
