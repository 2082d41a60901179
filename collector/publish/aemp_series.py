"""The AEMP time series (ISO/TS 15143-3:2016, 8.3): one machine's counter over a window,
``/Fleet/Equipment/ID/{EquipmentID}/{Series}/{startDateUTC}/{endDateUTC}/{pageNumber}``,
100 points a page with the standard's Links (self, prev, next, last).

A page is ``{Series}Messages`` (as published feeds name a series' root:
CumulativeOperatingHoursMessages, DistanceMessages), with ``version`` and
``snapshotTime`` like the Fleet root, its Links, then one ``{Series}`` element per point,
each with its ``datetime`` and the same children as in the snapshot. Every point is the
cumulative value at its instant (counted from the machine's first summary, not from the
window's start), so the last point of a window ending now equals the snapshot's value:

- CumulativeOperatingHours, FuelUsed: a point per measured operating hour, at the end of
  its logged time (a day without operating reports, which the snapshot counts from its
  cycles' span, has no points);
- CumulativeLoadCount, CumulativePayloadTotals: a point per loading cycle, at its end.

The machine id and the window are checked before any SQL is written (ids by
shared/ids.py's rule, instants parsed to datetimes), so they enter the SQL as literals
that cannot be anything else.
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Callable
from dataclasses import dataclass

from collector.publish.aemp import (
    FUEL_UNITS,
    KG_PER_TONNE,
    PAGE,
    PAYLOAD_UNITS,
    VERSION,
    page_links,
)
from shared import wire
from shared.ids import is_id

__all__ = ["SERIES", "series_page", "parse_instant", "Window"]

_AT = "'%Y-%m-%dT%H:%M:%SZ'"
_HOURS = """
WITH h AS (SELECT hour, sum(logged_s) AS s, max(logged_s) AS l, sum(fuel_l) AS f
           FROM operating WHERE machine_id = {m} GROUP BY hour),
     p AS (SELECT hour + to_seconds(l) AS ts,
                  sum(s) OVER (ORDER BY hour) / 3600 AS hours,
                  sum(f) OVER (ORDER BY hour) AS litres
           FROM h)
"""
_LOADS = """
WITH l AS (SELECT ended_at, seq, load FROM cycles
           WHERE machine_id = {m} AND kind LIKE '%loading'),
     p AS (SELECT ended_at AS ts,
                  count(*) OVER w AS loads, coalesce(sum(load) OVER w, 0) AS tonnes
           FROM l WINDOW w AS (ORDER BY ended_at, seq ROWS UNBOUNDED PRECEDING))
"""


def _hour(v) -> dict:
    return {"Hour": round(float(v), 2)}


def _fuel(v) -> dict:
    return {"FuelUnits": FUEL_UNITS, "FuelConsumed": round(float(v), 2)}


def _count(v) -> dict:
    return {"Count": int(v)}


def _payload(v) -> dict:
    return {"PayloadUnits": PAYLOAD_UNITS, "Payload": round(float(v) * KG_PER_TONNE, 3)}


#: the series served: name -> (the CTEs ending in p(ts, ...), p's column, the children)
SERIES: dict[str, tuple[str, str, Callable[[object], dict]]] = {
    "CumulativeOperatingHours": (_HOURS, "hours", _hour),
    "FuelUsed": (_HOURS, "litres", _fuel),
    "CumulativeLoadCount": (_LOADS, "loads", _count),
    "CumulativePayloadTotals": (_LOADS, "tonnes", _payload),
}


def parse_instant(text: str, what: str) -> dt.datetime:
    """An ISO 8601 instant with its UTC offset (``2026-01-02T03:04:05Z``), as UTC;
    ValueError naming ``what`` otherwise."""
    try:
        t = dt.datetime.fromisoformat(text)
    except ValueError:
        t = None
    if t is None or t.tzinfo is None:
        raise ValueError(f"{what} {text[:40]!r}: expected an ISO 8601 UTC instant, e.g. "
                         "2026-01-02T03:04:05Z")
    return t.astimezone(dt.UTC)


@dataclass(frozen=True)
class Window:
    """One series request: machine, series, the window [start, end] (UTC)."""

    machine: str
    name: str
    start: dt.datetime
    end: dt.datetime

    def __post_init__(self) -> None:
        if not is_id(self.machine):
            raise ValueError(f"equipment id {self.machine[:40]!r} is not an id")
        if self.name not in SERIES:
            raise LookupError(f"no time series {self.name[:40]!r}; served: "
                              + ", ".join(SERIES))
        if self.start > self.end:
            raise ValueError("startDateUTC is after endDateUTC")

    def text(self, t: dt.datetime) -> str:
        return t.strftime("%Y-%m-%dT%H:%M:%SZ")

    def href(self, base: str, k: int) -> str:
        return (f"{base}/Fleet/Equipment/ID/{self.machine}/{self.name}/"
                f"{self.text(self.start)}/{self.text(self.end)}/{k}")


def _rows(query: Callable[[str], wire.SqlResult], sql: str) -> list[tuple]:
    res = query(sql)
    if res.error:
        raise OSError(res.error)
    return [tuple(r) for r in res.rows]


def series_page(query: Callable[[str], wire.SqlResult], w: Window, k: int, base: str,
                taken: str) -> dict:
    """Page ``k`` (1-based) of the series ``w`` in its JSON form, linked under ``base``;
    IndexError past the last page (an empty window has one page without points)."""
    ctes, column, children = SERIES[w.name]
    lit = "'" + w.machine + "'"                   # an id: no quote can be in it
    where = (f"ts BETWEEN TIMESTAMPTZ '{w.start.isoformat()}' "
             f"AND TIMESTAMPTZ '{w.end.isoformat()}'")
    head = ctes.format(m=lit)
    ((total,),) = _rows(query, f"{head} SELECT count(*) FROM p WHERE {where}")
    n = max(1, math.ceil(total / PAGE))
    if not 1 <= k <= n:
        raise IndexError(f"no page {k}; pages 1 to {n}")
    points = _rows(query, f"{head} SELECT strftime(timezone('UTC', ts), {_AT}), {column} "
                          f"FROM p WHERE {where} ORDER BY ts, {column} "
                          f"LIMIT {PAGE} OFFSET {(k - 1) * PAGE}")
    body: dict = {"version": VERSION, "snapshotTime": taken,
                  "Links": page_links(k, n, lambda i: w.href(base, i))}
    if points:
        body[w.name] = [{"datetime": at, **children(v)} for at, v in points]
    return {f"{w.name}Messages": body}
