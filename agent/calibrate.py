"""Field calibration of the load model from buckets of known weight.

The operator runs normal loading cycles with buckets weighed on a scale and notes each
one's span and load. Each weighed bucket is paired with the loading cycle its span
covers most; equation (8), load = a * p + b, is then fitted by least squares to the
identifier's own pressure estimate p of those cycles (so whatever the production
sensor reads during a dynamic lift - line losses, friction, a pump margin - is in the
fit), and checked with leave-one-out residuals so that 10-12 buckets cannot overfit.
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

__all__ = ["Bucket", "Fit", "read_known", "pair", "fit", "PARAMS", "MIN_SPAN", "COVER"]

#: parameters of the fitted model (a, b); at least PARAMS + 2 buckets are needed
PARAMS = 2
#: the weighed loads must span at least this share of max_load (a fit over a narrow
#: range extrapolates badly to the rest)
MIN_SPAN = 0.4
#: a span "covers" a cycle when it holds at least this share of the cycle's duration
COVER = 0.5
#: a bucket is an outlier when its leave-one-out residual exceeds this many robust
#: standard deviations of all of them, and OUTLIER_FLOOR of max_load
OUTLIER_SD = 4.0
OUTLIER_FLOOR = 0.08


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
        if c.pressure is None:
            raise UsageError(f"{bk.name()}: its cycle ({c.start:g} s) has no pressure "
                             "estimate (no lift to dump height seen)")
        owner[id(c)] = bk
        out.append(c)
    return out


def _affine(p: np.ndarray, m: np.ndarray) -> tuple[float, float]:
    a, b = np.polyfit(p, m, 1)
    return float(a), float(b)


def fit(buckets: list[Bucket], cycles: list, max_load: float) -> Fit:
    """Fit load = a * p + b to the paired cycles' pressure estimates; errors for too few
    buckets, too narrow a load range, or an outlier (naming its span)."""
    if len(buckets) < PARAMS + 2:
        raise UsageError(f"{len(buckets)} weighed buckets: the load model has {PARAMS} "
                         f"parameters and needs at least {PARAMS + 2}")
    m = np.array([bk.load for bk in buckets])
    if np.ptp(m) < MIN_SPAN * max_load:
        raise UsageError(f"the weighed loads span {np.ptp(m):.2f} t, less than "
                         f"{MIN_SPAN:.0%} of max_load ({MIN_SPAN * max_load:.2f} t): weigh "
                         "part-filled buckets too")
    p = np.array([c.pressure for c in cycles], dtype=float)
    if np.ptp(p) <= 0:
        raise UsageError("every paired cycle has the same pressure estimate: no fit")
    a, b = _affine(p, m)
    loo = np.empty_like(m)
    for i in range(m.shape[0]):
        keep = np.arange(m.shape[0]) != i
        ai, bi = _affine(p[keep], m[keep])
        loo[i] = m[i] - (ai * p[i] + bi)
    spread = 1.4826 * float(np.median(np.abs(loo - np.median(loo))))
    limit = max(OUTLIER_SD * spread, OUTLIER_FLOOR * max_load)
    worst = int(np.argmax(np.abs(loo)))
    if abs(loo[worst]) > limit:
        raise UsageError(f"{buckets[worst].name()}: weighed {m[worst]:.2f} t but the other "
                         f"buckets predict {m[worst] - loo[worst]:.2f} t (an outlier: a "
                         "wrong note, or a bucket spilled?); correct or remove it")
    return Fit(a, b, p, m, a * p + b, loo)
