"""Weighbridge reconciliation: scale tickets in, matched to truck loads, per-machine ratio.

Every productivity figure rests on the bucket-load estimate, and a machine's load model
drifts (hydraulics wear, a sensor is replaced, oil warmer than at calibration). The
weighbridge weighs every truck that leaves the site, so its tickets are the reference:

    tickets CSV ─► parse (line by line) ─► tickets table ─► ticket_matches ─► machine_reconciliation
                   read_tickets            import_rows      (views.py)        machine_drift, flag

``fleet-collector tickets import FILE.csv`` writes the tickets through the collector's
single writer when one runs on the file (collector/ingest/admin.py), else into the file.
Tickets are identified by (customer, ticket id): a ticket already stored is never
changed, so importing the same file again adds nothing, and a row that gives a stored
id other content is refused.

The matching and the flag are SQL views (collector/usage/views.py) with the constants below.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import duckdb

from collector.store.fields import check_zone
from collector.usage.local_time import IcuZone
from collector.usage.match import rows_of
from shared import wire
from shared.errors import UsageError
from shared.ids import id_problem

__all__ = ["Ticket", "BadRow", "read_tickets", "import_rows", "check_row", "ROW_FIELDS",
           "MIN_LAG", "MAX_LAG", "TIE", "OUTLIER", "BAND", "MIN_TRUCKS", "DRIFT_WINDOW",
           "MAX_NET", "recalibration", "recalibration_text", "REQUIRED", "OPTIONAL"]

#: s: default matching window. A truck is weighed after its last bucket: at least
#: MIN_LAG later (set it to the shortest drive from the loading point to the scale with
#: --min-lag) and at most MAX_LAG (a truck not weighed within half an hour left by
#: another road, or its ticket is missing)
MIN_LAG = 0.0
MAX_LAG = 1800.0
#: s: a ticket is ambiguous when the two trucks that ended last before it (within its
#: window) ended less than this apart: two loaders finishing trucks together
TIE = 45.0
#: a matched ticket whose ratio ticket/estimate lies more than this share from its
#: machine's median of the day is an outlier (a truck the identifier split or missed a
#: bucket of, or a ticket matched to the wrong truck: one bucket in four), listed and
#: left out of the ratio
OUTLIER = 0.25
#: the flag: the machine's ratio ticket/estimate differs from 1 by more than BAND over at
#: least MIN_TRUCKS matched trucks. With 1% scale noise and 1-3% of estimate noise per
#: truck, the ratio over 20 trucks has a standard error of 0.3-0.7%; BAND leaves room for
#: 4 of those plus the 1% a field calibration itself leaves, and an 8% error stands far
#: outside it
BAND = 0.03
MIN_TRUCKS = 20
#: matched trucks in the rolling ratio of machine_drift (the drift plot, the latest flag)
DRIFT_WINDOW = 20
#: t: the largest net weight a ticket may carry (a large articulated hauler carries 60 t,
#: a road train about 100 t; mining trucks are not loaded by wheel loaders)
MAX_NET = 400.0
#: printable ASCII for ticket ids and haulers, 1-64 characters
_TEXT = re.compile(r"[\x21-\x7e](?:[\x20-\x7e]{0,62}[\x21-\x7e])?")
#: times a ticket may carry (epoch s): from 2000-01-01 to a day ahead of now
_EPOCH_MIN = float(wire.EPOCH_MIN)

REQUIRED = ("ticket_id", "customer", "weighed_at", "net_t")
OPTIONAL = ("hauler", "machine")
#: the fields of a row as the admin request carries them (collector/ingest/admin.py)
ROW_FIELDS = ("customer", "ticket_id", "weighed_at", "net_t", "hauler", "machine",
              "min_lag_s", "max_lag_s", "source")


@dataclass(frozen=True)
class Ticket:
    line: int              # line of the CSV file (the header is line 1)
    customer: str
    ticket_id: str
    weighed_at: float      # Unix s
    net_t: float
    hauler: str | None
    machine: str | None
    min_lag_s: float
    max_lag_s: float
    source: str

    def row(self) -> list:
        return [self.customer, self.ticket_id, self.weighed_at, self.net_t, self.hauler,
                self.machine, self.min_lag_s, self.max_lag_s, self.source]


@dataclass(frozen=True)
class BadRow:
    line: int
    column: str | None
    why: str

    def text(self, path: str) -> str:
        col = f" column {self.column}:" if self.column else ""
        return f"{path}:{self.line}:{col} {self.why}"


def _parse_time(text: str, zone: IcuZone | None) -> float:
    """Unix s of an ISO 8601 time; one without a UTC offset is read in ``zone`` (by the
    rules the views count local days with)."""
    s = text.strip()
    try:
        t = dt.datetime.fromisoformat(s)
    except ValueError:
        raise ValueError(f"{s!r} is not an ISO 8601 time (e.g. 2026-12-14T08:12:31+01:00)"
                         ) from None
    if t.tzinfo is None:
        if zone is None:
            raise ValueError(f"{s!r} has no UTC offset: give one (+01:00, Z) or --tz ZONE")
        at = zone.instants(t)
        if not at:
            raise ValueError(f"{s!r} does not exist in {zone.key} (clocks went forward)")
        if len(at) > 1:
            raise ValueError(f"{s!r} is ambiguous in {zone.key} (clocks went back): give "
                             "its UTC offset")
        return at[0]
    return t.timestamp()


def _tonnes(text: str, comma: bool) -> float:
    s = text.strip()
    if comma:
        s = s.replace(",", ".")
    try:
        v = float(s)
    except ValueError:
        raise ValueError(f"{text.strip()!r} is not a number of tonnes (e.g. 24.36)") from None
    if not math.isfinite(v) or not 0 < v <= MAX_NET:
        kg = " (kilograms? net_t is in tonnes)" if math.isfinite(v) and v > 1000 else ""
        raise ValueError(f"{text.strip()!r}: net tonnes must lie in (0, {MAX_NET:g}]{kg}")
    return v


def check_row(row: list) -> Ticket:
    """A row as the admin request carries it (ROW_FIELDS), checked: the collector takes
    nothing on trust. ValueError says what is wrong."""
    if not isinstance(row, list) or len(row) != len(ROW_FIELDS):
        raise ValueError(f"a ticket row has {len(ROW_FIELDS)} fields: {', '.join(ROW_FIELDS)}")
    cust, tid, at, net, hauler, machine, lo, hi, source = row
    for why in (id_problem(cust, "customer"),
                None if machine is None else id_problem(machine, "machine id")):
        if why:
            raise ValueError(why)
    if not isinstance(tid, str) or not _TEXT.fullmatch(tid):
        raise ValueError(f"ticket id {tid!r}: 1-64 printable ASCII characters")
    if hauler is not None and (not isinstance(hauler, str) or not _TEXT.fullmatch(hauler)):
        raise ValueError(f"hauler {hauler!r}: 1-64 printable ASCII characters")
    nums = (at, net, lo, hi)
    if not all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
               for x in nums):
        raise ValueError("weighed_at, net_t and the window must be finite numbers")
    import time
    if not _EPOCH_MIN <= at <= time.time() + 86400:
        raise ValueError(f"ticket {tid}: weighed_at must lie from 2000-01-01 to a day ahead")
    if not 0 < net <= MAX_NET:
        raise ValueError(f"ticket {tid}: net tonnes must lie in (0, {MAX_NET:g}]")
    if not 0 <= lo < hi <= 86400:
        raise ValueError(f"ticket {tid}: the window needs 0 <= min lag < max lag <= 86400 s")
    if not isinstance(source, str) or len(source) > 256:
        raise ValueError("source: a file name of at most 256 characters")
    return Ticket(0, cust, tid, float(at), float(net), hauler, machine, float(lo), float(hi),
                  source)


def read_tickets(path: str | Path, tz: str | None = None, min_lag: float = MIN_LAG,
                 max_lag: float = MAX_LAG) -> tuple[list[Ticket], list[BadRow]]:
    """The tickets of a weighbridge CSV file and its bad rows (each with its line).

    A header row names the columns, in any order and case: ticket_id, customer,
    weighed_at (ISO 8601; without a UTC offset read in ``tz``), net_t (tonnes, a
    decimal with '.'), and optionally hauler and machine (the loader, when the scale
    records it). A file whose header is split by ';' (a spreadsheet export in a locale
    with decimal commas) is read with ';' and decimal commas. Blank lines are skipped.
    A ticket id that repeats in the file with the same content is read once; with other
    content, the later row is bad."""
    zone = IcuZone(check_zone(tz)) if tz is not None else None
    try:
        return _read_rows(Path(path), zone, min_lag, max_lag)
    finally:
        if zone is not None:
            zone.close()


def _read_rows(p: Path, zone: IcuZone | None, min_lag: float, max_lag: float
               ) -> tuple[list[Ticket], list[BadRow]]:
    if not 0 <= min_lag < max_lag <= 86400:
        raise UsageError(f"--min-lag {min_lag:g} / --max-lag {max_lag:g}: need 0 <= min lag "
                         "< max lag <= 86400 s")
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise UsageError(f"{p}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    first = text.split("\n", 1)[0]
    semi = ";" in first and "," not in first
    rd = csv.reader(io.StringIO(text), delimiter=";" if semi else ",")
    names = _header(p, rd)
    col = {n: i for i, n in enumerate(names)}
    out: list[Ticket] = []
    bad: list[BadRow] = []
    seen: dict[tuple[str, str], Ticket] = {}
    for rec in rd:
        line = rd.line_num
        if not rec or all(not c.strip() for c in rec):
            continue
        if len(rec) != len(names):
            bad.append(BadRow(line, None, f"{len(rec)} fields, the header has {len(names)}"))
            continue
        cell = {n: rec[i].strip() for n, i in col.items()}
        try:
            at, net, hauler, machine = _cells(cell, zone, semi)
        except _BadCell as e:
            bad.append(BadRow(line, e.column, str(e)))
            continue
        t = Ticket(line, cell["customer"], cell["ticket_id"], at, net, hauler, machine,
                   float(min_lag), float(max_lag), p.name)
        k = (t.customer, t.ticket_id)
        if k in seen:
            if _content(seen[k]) != _content(t):
                bad.append(BadRow(line, "ticket_id", f"ticket {t.ticket_id} of {t.customer} "
                                  f"is on line {seen[k].line} with other content"))
            continue
        seen[k] = t
        out.append(t)
    return out, bad


def _header(p: Path, rd: Iterator[list[str]]) -> list[str]:
    """The column names of the header row, checked (UsageError naming line 1)."""
    try:
        header = next(rd)
    except StopIteration:
        raise UsageError(f"{p}:1: empty file (expected a header: "
                         f"{', '.join(REQUIRED + OPTIONAL)})") from None
    names = [h.strip().lower() for h in header]
    missing = [c for c in REQUIRED if c not in names]
    if missing:
        raise UsageError(f"{p}:1: the header lacks column {', '.join(missing)} (expected "
                         f"{', '.join(REQUIRED)}, optionally {', '.join(OPTIONAL)})")
    dup = sorted({n for n in names if names.count(n) > 1 and n})
    if dup:
        raise UsageError(f"{p}:1: column {', '.join(dup)} appears twice in the header")
    return names


class _BadCell(ValueError):
    """A cell that breaks its column's rule (``column``)."""

    def __init__(self, column: str, why: str) -> None:
        super().__init__(why)
        self.column = column


def _cells(cell: dict[str, str], zone: IcuZone | None,
           comma: bool) -> tuple[float, float, str | None, str | None]:
    """A row's weighed_at, net_t, hauler and machine, each checked in the order of the
    columns (the customer and ticket id first); _BadCell for the first bad one."""
    c = "customer"
    try:
        why = id_problem(cell[c], "customer")
        if why:
            raise ValueError(why)
        c = "ticket_id"
        if not _TEXT.fullmatch(cell[c]):
            raise ValueError(f"ticket id {cell[c]!r}: 1-64 printable ASCII characters")
        c = "weighed_at"
        at = _parse_time(cell[c], zone)
        if at < _EPOCH_MIN:
            raise ValueError(f"{cell[c]!r} is before 2000-01-01")
        c = "net_t"
        net = _tonnes(cell[c], comma)
        c = "hauler"
        hauler = cell.get(c) or None
        if hauler is not None and not _TEXT.fullmatch(hauler):
            raise ValueError(f"hauler {hauler!r}: 1-64 printable ASCII characters")
        c = "machine"
        machine = cell.get(c) or None
        why = None if machine is None else id_problem(machine, "machine id")
        if why:
            raise ValueError(why)
    except ValueError as e:
        raise _BadCell(c, str(e)) from None
    return at, net, hauler, machine


def _content(t: Ticket) -> tuple:
    """What makes two rows of one ticket id the same ticket (the window is the import's,
    not the ticket's)."""
    return (round(t.weighed_at, 3), round(t.net_t, 6), t.hauler, t.machine)


def import_rows(con: duckdb.DuckDBPyConnection, tickets: list[Ticket], now: float,
                atomic: bool = True) -> dict:
    """Store tickets in one transaction: new ones are inserted, ones held with the same
    content are duplicates, ones held with other content are conflicts (never
    overwritten). With ``atomic`` and any conflict, nothing is stored. Returns
    {"stored": n, "duplicates": n, "conflicts": [ticket ids], "unknown_customers":
    [customers with no machine in the registry]}."""
    if not tickets:
        return {"stored": 0, "duplicates": 0, "conflicts": [], "unknown_customers": []}
    cols = {f: [getattr(t, f) for t in tickets] for f in
            ("customer", "ticket_id", "weighed_at", "net_t", "hauler", "machine",
             "min_lag_s", "max_lag_s", "source")}
    import numpy as np
    arrays = {k: np.array(v, dtype=object if k in ("customer", "ticket_id", "hauler",
                                                    "machine", "source") else np.float64)
              for k, v in cols.items()}
    arrays["i"] = np.arange(len(tickets), dtype=np.int64)
    con.execute("BEGIN TRANSACTION").fetchall()
    try:
        con.register("_tk", arrays)
        held = con.execute(
            "SELECT b.i, round(epoch(k.weighed_at), 3) = round(b.weighed_at, 3) "
            "AND round(k.net_t, 6) = round(b.net_t, 6) AND k.hauler IS NOT DISTINCT FROM "
            "CAST(b.hauler AS VARCHAR) AND k.machine_id IS NOT DISTINCT FROM "
            "CAST(b.machine AS VARCHAR) "
            "FROM _tk b JOIN tickets k ON k.customer_id = b.customer "
            "AND k.ticket_id = b.ticket_id").fetchall()
        same = {int(i) for i, eq in held if eq}
        conflicts = sorted(int(i) for i, eq in held if not eq)
        stored = 0
        if not (atomic and conflicts):
            stored = len(con.execute(
                "INSERT INTO tickets SELECT customer, ticket_id, to_timestamp(weighed_at), "
                "net_t, CAST(hauler AS VARCHAR), CAST(machine AS VARCHAR), min_lag_s, "
                "max_lag_s, CAST(source AS VARCHAR), to_timestamp(?) "
                "FROM _tk WHERE NOT list_contains(?, i) ON CONFLICT DO NOTHING "
                "RETURNING ticket_id", [now, sorted(same | set(conflicts))]).fetchall())
        unknown = [r[0] for r in con.execute(
            "SELECT DISTINCT customer FROM _tk WHERE customer NOT IN "
            "(SELECT customer_id FROM machines) ORDER BY 1").fetchall()]
        con.unregister("_tk")
        con.execute("COMMIT").fetchall()
    except BaseException:
        con.execute("ROLLBACK").fetchall()
        raise
    return {"stored": stored, "duplicates": len(same),
            "conflicts": [tickets[i].ticket_id for i in conflicts],
            "unknown_customers": unknown}


def recalibration(query, customer: str | None = None) -> dict[str, dict]:
    """Per machine (of ``customer`` or all): its latest reconciliation state, for
    ``match`` and ``report``: the rolling ratio over its last DRIFT_WINDOW matched
    trucks (machine_drift) and whether it is flagged. Machines without tickets are
    absent."""
    where = "" if customer is None else \
        " WHERE customer_id = '" + customer.replace("'", "''") + "'"
    rows = rows_of(query(
        "SELECT customer_id, machine_id, weighed_at, n, ratio, flag FROM ("
        "SELECT *, row_number() OVER (PARTITION BY machine_id ORDER BY weighed_at DESC, "
        f"ticket_id DESC) AS k FROM machine_drift{where}) WHERE k = 1 ORDER BY machine_id"))
    return {r["machine_id"]: r for r in rows}


def recalibration_text(state: dict) -> str:
    """One line on a machine's reconciliation for ``match``."""
    r = state["ratio"]
    pct = "n/a" if r is None else f"{100 * (r - 1):+.1f}%"
    base = (f"weighbridge: tickets {pct} against the load estimate over its last "
            f"{state['n']} matched trucks")
    if state["flag"]:
        return (f"{base}, beyond +-{100 * BAND:.0f}%: RECALIBRATE the load model "
                "(loader-agent calibrate); until then use the reconciled tonnage "
                "(machine_reconciliation)")
    if state["n"] < MIN_TRUCKS:
        return f"{base} (the flag needs {MIN_TRUCKS})"
    return f"{base}, within +-{100 * BAND:.0f}%"
