"""Configuration matching: which of a maker's options suit how each machine is used.

The catalog (``collector/usage/catalog.toml``, or ``--catalog FILE``) states each option's
conditions over ``machine_profile`` figures; here they become SQL, so the same rules
give ``fleet-collector match`` and the ``recommendations`` view.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from shared import wire
from shared.errors import UsageError
from shared.tomlfile import read_toml

__all__ = ["Option", "load_catalog", "recommendations_sql", "match", "Recommendation",
           "rows_of"]

_OPS = {">=", "<=", ">", "<"}
FIGURES = ("operating_h", "short_share", "long_share", "cleaning_share", "idle_share",
           "long_of_loading", "loads_per_h", "tonnes_per_h", "tonnes_per_l", "fuel_per_h",
           "load_mean", "load_p10", "load_p90", "fill_mean", "cycle_s_median", "cycle_s_p90",
           "carry_m_median", "r_m_median", "max_load")


@dataclass(frozen=True)
class Condition:
    figure: str
    op: str
    value: float
    label: str
    format: str = ".2f"
    unit: str = ""

    def sql(self) -> str:
        return f"(coalesce({self.figure} {self.op} {float(self.value)!r}, false))"

    def explain(self, v: float | None) -> str:
        shown = "n/a" if v is None else format(v, self.format)
        return f"{self.label} {shown}{self.unit}"


@dataclass(frozen=True)
class Option:
    id: str
    name: str
    group: str
    weight: int
    why: str
    conditions: tuple[Condition, ...]


@dataclass(frozen=True)
class Recommendation:
    customer_id: str
    machine_id: str
    option: Option
    figures: dict[str, float | None]

    def explanation(self) -> str:
        facts = ", ".join(c.explain(self.figures.get(c.figure)) for c in self.option.conditions)
        return f"{facts} -> {self.option.name}: {self.option.why}"


#: the range of an option's weight
WEIGHT_MAX = 1_000_000


def load_catalog(path: str | Path | None = None) -> list[Option]:
    data, where = read_toml(path, "collector.usage", "catalog.toml", "the catalog", UsageError)
    items = data.get("option", [])
    if not isinstance(items, list):
        raise UsageError(f"{where}: option must be [[option]] tables")
    out = [_option(o, f"{where}: option[{i}]") for i, o in enumerate(items)]
    if not out:
        raise UsageError(f"{where}: no [[option]] tables")
    return out


def _option(o: object, at: str) -> Option:
    """One [[option]] table, checked key by key (its text and numbers become SQL)."""
    if not isinstance(o, dict) or not isinstance(o.get("conditions"), list):
        raise UsageError(f"{at}: expected a table with a list of conditions")
    try:
        conds = tuple(Condition(**c) for c in o["conditions"])
        opt = Option(o["id"], o["name"], o.get("group", ""), o.get("weight", 50),
                     o.get("why", ""), conds)
    except (KeyError, TypeError) as e:
        raise UsageError(f"{at}: {e}") from None
    for k in ("id", "name", "group", "why"):
        if not isinstance(getattr(opt, k), str):
            raise UsageError(f"{at}: {k} must be a string")
    w = opt.weight
    if isinstance(w, bool) or not isinstance(w, int | float) or not -WEIGHT_MAX <= w <= WEIGHT_MAX \
            or w != int(w):
        raise UsageError(f"{at}: weight must be a whole number, {-WEIGHT_MAX} to "
                         f"{WEIGHT_MAX}, got {w!r:.40}")
    for j, c in enumerate(conds):
        _check_condition(c, f"{at}: conditions[{j}]")
    if not opt.id.replace("_", "").isalnum():
        raise UsageError(f"{at}: id {opt.id!r} must be letters, digits and _")
    return Option(opt.id, opt.name, opt.group, int(w), opt.why, conds)


def _check_condition(c: Condition, at: str) -> None:
    if c.figure not in FIGURES:
        raise UsageError(f"{at}: unknown figure {c.figure!r:.40}; expected one of "
                         f"{', '.join(FIGURES)}")
    if c.op not in _OPS:
        raise UsageError(f"{at}: op must be one of {', '.join(sorted(_OPS))}")
    v = c.value
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise UsageError(f"{at}: value must be a finite number, got {v!r:.40}")
    if not (isinstance(c.label, str) and isinstance(c.unit, str) and isinstance(c.format, str)):
        raise UsageError(f"{at}: label, unit and format must be strings")
    try:
        format(1.0, c.format)
    except ValueError:
        raise UsageError(f"{at}: format {c.format!r:.40} is no format for a number (e.g. "
                         "\".2f\", \".0%\")") from None


def recommendations_sql(catalog: list[Option]) -> str:
    """One row per (machine, recommended option); the profile is computed once."""
    parts = []
    for o in catalog:
        cond = " AND ".join(c.sql() for c in o.conditions)
        name = o.name.replace("'", "''")
        parts.append(f"SELECT customer_id, machine_id, '{o.id}' AS option_id, '{name}' AS "
                     f"option, {o.weight} AS weight FROM p WHERE {cond}")
    return ("WITH p AS MATERIALIZED (SELECT * FROM machine_profile) "
            + " UNION ALL ".join(parts))


def rows_of(res: wire.SqlResult) -> list[dict]:
    """The rows of a query result as dicts; a failed query raises ValueError."""
    if res.error:
        raise ValueError(res.error)
    return [dict(zip(res.columns, r, strict=True)) for r in res.rows]


def match(query: Callable[[str], wire.SqlResult], catalog: list[Option],
          customer: str | None = None
          ) -> tuple[dict[str, dict[str, float | None]], list[Recommendation]]:
    """(figures per machine, recommendations ranked by weight within each machine), for
    one customer or all. ``query`` runs SQL (offline file or running collector)."""
    where = "" if customer is None else \
        " WHERE customer_id = '" + customer.replace("'", "''") + "'"
    profiles = rows_of(query(f"SELECT * FROM machine_profile{where} "
                             "ORDER BY customer_id, machine_id"))
    recs = rows_of(query("SELECT customer_id, machine_id, option_id FROM ("
                         f"{recommendations_sql(catalog)}){where} "
                         "ORDER BY customer_id, machine_id, weight DESC, option_id"))
    figs = {p["machine_id"]: {f: None if p.get(f) is None else float(p[f]) for f in FIGURES}
            for p in profiles}
    by_id = {o.id: o for o in catalog}
    return figs, [Recommendation(r["customer_id"], r["machine_id"], by_id[r["option_id"]],
                                 figs[r["machine_id"]]) for r in recs]
