"""The fleet database (DuckDB): tables, idempotent ingest, read-only queries.

One writer: the ingest thread owns the write connection (DuckDB allows one writing
process; within it, cursors share the database). Cycles are keyed by
(machine_id, seq), so a batch sent twice adds nothing (ON CONFLICT DO NOTHING).
"""

from __future__ import annotations

import datetime as dt
import decimal
import math
import re
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import duckdb
import msgspec
import numpy as np

from shared import wire

__all__ = ["Store", "SCHEMA", "QueryError", "ReadOnlyError", "Rows", "check_read_only",
           "check_zone", "mark_path", "reject_source", "REJECT_SAMPLE", "REJECT_PAYLOAD",
           "table_ddl", "table_names", "check_machine_field", "MACHINE_FIELDS"]

SCHEMA = """
CREATE TABLE IF NOT EXISTS cycles (
    customer_id VARCHAR NOT NULL,
    machine_id  VARCHAR NOT NULL,
    seq         BIGINT NOT NULL,
    kind        VARCHAR NOT NULL,
    started_at  TIMESTAMPTZ NOT NULL,
    ended_at    TIMESTAMPTZ NOT NULL,
    events      VARCHAR NOT NULL,
    distance    DOUBLE,
    load        DOUBLE,
    fuel        DOUBLE NOT NULL,
    edits       INTEGER NOT NULL DEFAULT 0,
    operator    VARCHAR,
    received_at TIMESTAMPTZ NOT NULL,
    load_sd     DOUBLE,               -- t, one standard deviation of load (NULL: not sent)
    PRIMARY KEY (machine_id, seq)
);
CREATE TABLE IF NOT EXISTS machines (
    machine_id  VARCHAR PRIMARY KEY,
    customer_id VARCHAR NOT NULL,
    model       VARCHAR,
    max_load    DOUBLE,
    software    VARCHAR,
    first_seen  TIMESTAMPTZ,
    last_seen   TIMESTAMPTZ,
    tz          VARCHAR,     -- IANA time zone of the machine's days, NULL for UTC
    oem_name    VARCHAR,     -- the maker (AEMP OEMName), set by the office, NULL: unknown
    serial_number VARCHAR,   -- the maker's serial number, set by the office, NULL: unknown
    pin         VARCHAR      -- product identification number (ISO 10261), NULL: unknown
);
CREATE TABLE IF NOT EXISTS rejected (
    received_at TIMESTAMPTZ NOT NULL,
    key         VARCHAR,
    reason      VARCHAR NOT NULL,
    payload     BLOB
);
CREATE TABLE IF NOT EXISTS rejected_counts (
    minute      TIMESTAMPTZ NOT NULL,   -- start of the UTC minute
    source      VARCHAR NOT NULL,       -- customer/machine of the key, or (invalid key)
    count       BIGINT NOT NULL,        -- every rejection, recorded in rejected or not
    PRIMARY KEY (source, minute)
);
CREATE TABLE IF NOT EXISTS operating (
    customer_id VARCHAR NOT NULL,
    machine_id  VARCHAR NOT NULL,
    source      VARCHAR NOT NULL,
    hour        TIMESTAMPTZ NOT NULL,
    logged_s    DOUBLE NOT NULL,
    engine_s    DOUBLE NOT NULL,
    fuel_l      DOUBLE NOT NULL,
    received_at TIMESTAMPTZ NOT NULL,
    PRIMARY KEY (machine_id, source, hour)
);
CREATE TABLE IF NOT EXISTS quarantine (
    received_at TIMESTAMPTZ NOT NULL,
    customer_id VARCHAR NOT NULL,
    machine_id  VARCHAR NOT NULL,
    seq         BIGINT NOT NULL,
    reason      VARCHAR NOT NULL,
    stored      VARCHAR,
    received    VARCHAR,
    payload     BLOB
);
CREATE TABLE IF NOT EXISTS collector_state (
    key   VARCHAR PRIMARY KEY,
    value BIGINT NOT NULL
);
CREATE TABLE IF NOT EXISTS tickets (
    customer_id VARCHAR NOT NULL,
    ticket_id   VARCHAR NOT NULL,
    weighed_at  TIMESTAMPTZ NOT NULL,
    net_t       DOUBLE NOT NULL,      -- t, as the weighbridge weighed it
    hauler      VARCHAR,
    machine_id  VARCHAR,              -- the loader, where the scale records it
    min_lag_s   DOUBLE NOT NULL,      -- the matching window of its import: the truck's
    max_lag_s   DOUBLE NOT NULL,      -- last bucket ended this long before weighed_at
    source      VARCHAR,              -- the file it came from
    imported_at TIMESTAMPTZ NOT NULL,
    PRIMARY KEY (customer_id, ticket_id)
);
CREATE TABLE IF NOT EXISTS presence (
    customer_id VARCHAR,
    machine_id  VARCHAR,
    online      BOOLEAN,
    seen_at     TIMESTAMPTZ
);
"""

#: rows in ``rejected`` per source (customer/machine) and minute, and in all per minute;
#: the payload kept in each, bytes; distinct sources counted apart per minute
REJECT_SAMPLE = 20
REJECT_SAMPLE_ALL = 200
REJECT_PAYLOAD = 1024
REJECT_SOURCES = 1000


def reject_source(key: str) -> str:
    """Whom a rejected message is counted against: the customer/machine of its key, or
    "(invalid key)" when the key names no valid ids."""
    from shared.ids import is_id
    parts = str(key).split("/")
    if len(parts) == 4 and parts[0] == "fleet" and is_id(parts[1]) and is_id(parts[2]):
        return f"{parts[1]}/{parts[2]}"
    return "(invalid key)"


def table_names(con: duckdb.DuckDBPyConnection) -> set[str]:
    """The tables (and views) a connection sees."""
    return {r[0] for r in con.execute(
        "SELECT table_name FROM information_schema.tables").fetchall()}


def table_ddl() -> dict[str, str]:
    """Each table's CREATE statement, by table name."""
    out = {}
    for stmt in SCHEMA.split(";"):
        if stmt.strip():
            out[stmt.split()[5]] = stmt.strip()
    return out


class QueryError(ValueError):
    """A query that cannot run or stopped: its message is for the user."""


class ReadOnlyError(QueryError):
    """A statement that would write, or is not a query."""


_LEADING_COMMENT = re.compile(r"\s*(--[^\n]*(\n|$)|/\*.*?\*/)", re.S)
_EXPLAIN = re.compile(r"\s*EXPLAIN\b(\s+(?P<analyze>ANALY[SZ]E)\b)?\s*(\([^()]*\))?", re.I)


def _explained(text: str) -> tuple[str, bool] | None:
    """The statement an EXPLAIN statement explains and whether it is EXPLAIN ANALYZE,
    or None if it cannot be told."""
    while m := _LEADING_COMMENT.match(text):
        text = text[m.end():]
    m = _EXPLAIN.match(text)
    return (text[m.end():], m.group("analyze") is not None) if m else None


def check_read_only(con: duckdb.DuckDBPyConnection, sql: str) -> None:
    """One query: a SELECT (WITH ... SELECT, FROM-first and VALUES included), or EXPLAIN
    of one. Refused: more than one statement, EXPLAIN ANALYZE (it runs what it explains),
    and every other statement type (PRAGMA, COPY, ATTACH, SET, CALL, writes, DDL...).
    This is the first of three walls: the SQL face also runs each query in a read-only
    transaction, on a database whose file access is off (Store.confine)."""
    try:
        stmts = con.extract_statements(sql)
    except duckdb.Error as e:
        raise ReadOnlyError(f"cannot parse: {e}") from None
    if not stmts:
        raise ReadOnlyError("no statement")
    if len(stmts) > 1:
        raise ReadOnlyError(f"one statement at a time, not {len(stmts)}")
    s = stmts[0]
    name = str(s.type).rsplit(".", 1)[-1]
    if name == "EXPLAIN":
        inner = _explained(s.query)
        if inner is None:
            raise ReadOnlyError("only EXPLAIN of a query is allowed here")
        if inner[1]:
            raise ReadOnlyError("only queries are allowed here, not EXPLAIN ANALYZE "
                                "(it runs the statement; EXPLAIN without ANALYZE shows "
                                "the plan)")
        try:
            check_read_only(con, inner[0])
        except ReadOnlyError as e:
            raise ReadOnlyError(f"EXPLAIN: {e}") from None
    elif name != "SELECT":
        raise ReadOnlyError(f"only queries are allowed here, not {name}")


def check_zone(name: str) -> str:
    """``name`` if it is an IANA time zone that both Python (zoneinfo) and DuckDB (ICU)
    know; ValueError otherwise (a zone the views cannot read would break them all)."""
    import zoneinfo
    try:
        if name not in zoneinfo.available_timezones():
            raise ValueError
        zoneinfo.ZoneInfo(name)
        with duckdb.connect() as con:
            con.execute("SELECT timezone(?, TIMESTAMPTZ '2000-01-01 00:00:00+00')",
                        [name]).fetchall()
    except (ValueError, duckdb.Error):
        raise ValueError(f"unknown time zone {name!r} (an IANA name, e.g. Europe/Stockholm "
                         "or America/Chicago)") from None
    return name


#: the registry's fields the office sets for the AEMP header (``machines --oem`` ...)
MACHINE_FIELDS = ("oem_name", "serial_number", "pin")
#: characters at most in one of them
MACHINE_FIELD_LEN = 64


def check_machine_field(field: str, value: str | None) -> str | None:
    """``value`` for the registry field ``field`` (None for "": clear it); ValueError
    naming the field and the rule otherwise."""
    if field not in MACHINE_FIELDS:
        raise ValueError(f"unknown machine field {field!r} (one of {', '.join(MACHINE_FIELDS)})")
    if value is None or value == "":
        return None
    if not isinstance(value, str) or len(value) > MACHINE_FIELD_LEN \
            or not value.isprintable() or value != value.strip():
        raise ValueError(f"{field} {ascii(value)[:80]}: expected printable text of 1 to "
                         f"{MACHINE_FIELD_LEN} characters, no leading or trailing spaces")
    return value


def _plain(x):
    """A value msgpack can carry."""
    if x is None or isinstance(x, bool | int | str | bytes):
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else str(x)
    if isinstance(x, dt.datetime | dt.date | dt.time):
        return x.isoformat()
    if isinstance(x, decimal.Decimal):
        return float(x)
    if isinstance(x, uuid.UUID | dt.timedelta):
        return str(x)
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    return str(x)


#: s: a stored start may differ from the start as sent by the timestamp's rounding
#: (microseconds); a generous bound, since a look-up too many only costs time
_STORED_RESOLUTION = 1e-3


def _json(c: wire.CycleSummary) -> str:
    """A summary as a JSON object (the wire form is an array)."""
    return msgspec.json.encode(msgspec.structs.asdict(c)).decode()


def mark_path(db: str | Path) -> Path:
    """Where the collector notes how many ingest transactions it has committed."""
    return Path(str(db) + ".commits")


class Rows:
    """A query's result read in chunks of plain values, in memory bounded by the chunk
    size whatever the result's size. At most ``max_rows`` rows (None: all) come out of
    ``chunks()``; the rows after them are counted, not kept, for up to ``count_for``
    seconds: afterwards ``left_out`` says how many (at least, unless ``exact``).
    ``timeout`` (seconds, None: none) interrupts the whole query, fetching included.
    ``read_only``: the query runs in a read-only transaction (rolled back at ``close``),
    so even a statement the check let through cannot write to the database."""

    def __init__(self, con: duckdb.DuckDBPyConnection, sql: str,
                 max_rows: int | None = None, chunk: int = 2048,
                 timeout: float | None = None, count_for: float = 30.0,
                 read_only: bool = False) -> None:
        check_read_only(con, sql)
        self.max_rows, self.chunk, self.count_for = max_rows, max(1, chunk), count_for
        self.timeout = timeout
        self.shown = 0
        self.left_out = 0
        self.exact = True
        self._timer = None
        self._con = con
        self._txn = False
        if read_only:
            con.execute("BEGIN TRANSACTION READ ONLY").fetchall()
            self._txn = True
        if timeout is not None:
            self._timer = threading.Timer(timeout, con.interrupt)
            self._timer.daemon = True
            self._timer.start()
        try:
            self._rel = con.execute(sql)
        except duckdb.Error as e:
            self.close()
            raise self._error(e) from None
        desc = self._rel.description or []
        self.columns = [d[0] for d in desc]
        self.types = [str(d[1]) for d in desc]

    def _error(self, e: duckdb.Error) -> QueryError:
        if isinstance(e, duckdb.InterruptException) and self.timeout is not None:
            return QueryError(f"query stopped after the {self.timeout:g} s limit")
        return QueryError(str(e))

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        if self._txn:
            self._txn = False
            try:
                self._con.execute("ROLLBACK").fetchall()
            except duckdb.Error:
                pass                  # no transaction left to end (an interrupted query)

    def __enter__(self) -> Rows:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def chunks(self) -> Iterator[list[list]]:
        try:
            while self.max_rows is None or self.shown < self.max_rows:
                n = self.chunk if self.max_rows is None else \
                    min(self.chunk, self.max_rows - self.shown)
                rows = self._rel.fetchmany(n)
                if not rows:
                    return
                self.shown += len(rows)
                yield [[_plain(v) for v in r] for r in rows]
            end = time.monotonic() + self.count_for
            while True:                       # the rest: counted, never kept
                rows = self._rel.fetchmany(max(self.chunk, 8192))
                self.left_out += len(rows)
                if not rows:
                    return
                if time.monotonic() >= end:
                    self.exact = self._rel.fetchmany(1) == []
                    self.left_out += not self.exact
                    return
        except duckdb.Error as e:
            raise self._error(e) from None

    def result(self) -> wire.SqlResult:
        """All the rows at once (for small results)."""
        rows = [r for part in self.chunks() for r in part]
        return wire.SqlResult(wire.SCHEMA_VERSION, self.columns, self.types, rows,
                              truncated=self.left_out > 0)


class Store:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._mark = mark_path(self.path)
        try:
            noted = int(self._mark.read_text().split()[0])
        except (OSError, ValueError, IndexError):
            noted = None
        self.con = duckdb.connect(str(self.path))
        self.con.execute(SCHEMA).fetchall()
        # a file from before time zones: the column at the end, as in SCHEMA
        self.con.execute("ALTER TABLE machines ADD COLUMN IF NOT EXISTS tz VARCHAR").fetchall()
        # a file from before the AEMP header fields: the same, in SCHEMA's order
        for col in MACHINE_FIELDS:
            self.con.execute(f"ALTER TABLE machines ADD COLUMN IF NOT EXISTS {col} VARCHAR"
                             ).fetchall()
        # a file from before the load's uncertainty (schema 4): the column at the end
        self.con.execute("ALTER TABLE cycles ADD COLUMN IF NOT EXISTS load_sd DOUBLE"
                         ).fetchall()
        from collector.views import create_views
        create_views(self.con)
        # the SQL face's own connection to the same database, used by one thread only
        # (each further SQL worker takes its own: reader_cursor())
        self.reader = self.con.cursor()
        self.instance = uuid.uuid4().hex[:12]    # changes at every start: agents re-hello
        rows = self._run("SELECT value FROM collector_state WHERE key = 'commits'")
        if not rows:
            self._run("INSERT INTO collector_state VALUES ('commits', 0)")
        self.commits = int(rows[0][0]) if rows else 0
        # this database's name in a lake shared by several collectors (collector/lake.py)
        from collector.lake import SHARD_KEY, new_shard_id
        if not self._run("SELECT 1 FROM collector_state WHERE key = ?", [SHARD_KEY]):
            self._run("INSERT INTO collector_state VALUES (?, ?)", [SHARD_KEY, new_shard_id()])
        #: per machine, the latest cycle start held (epoch s): a cycle starting later
        #: cannot be held already, so most batches need no look-up by content
        self._latest: dict[str, float] = {}
        #: rejections recorded in the current minute, per source and in all (sampling)
        self._rej_minute, self._rej_rows, self._rej_all = -1, {}, 0
        #: transactions this collector had committed that the file no longer holds
        self.lost_commits = max(noted - self.commits, 0) if noted is not None else 0
        self._note()

    def confine(self, allowed_dirs: list[str | Path] = (),
                memory_limit: str | None = None) -> None:
        """Lock the database down for serving queries: no file access but the database's
        own files (its spill directory included) and ``allowed_dirs`` (the Parquet
        export), an optional memory limit (DuckDB's syntax: '4GB', '50%'), and the
        configuration locked, so no query can undo it."""
        if memory_limit is not None:
            try:
                self._run(f"SET memory_limit = '{memory_limit.replace(chr(39), '')}'")
            except duckdb.Error as e:
                raise ValueError(f"memory limit {memory_limit!r}: {e}") from None
        dirs = [Path(d).resolve() for d in allowed_dirs]
        dirs.append(Path(str(self.path) + ".tmp").resolve())
        listed = ", ".join("'" + (str(d) + "/").replace("'", "''") + "'" for d in dirs)
        self._run(f"SET allowed_directories = [{listed}]")
        self._run("SET enable_external_access = false")
        self._run("SET lock_configuration = true")

    def reader_cursor(self) -> duckdb.DuckDBPyConnection:
        """One more connection to the database for a query thread of its own."""
        return self.con.cursor()

    def close(self) -> None:
        try:
            self.reader.close()
            self.checkpoint()
        finally:
            self.con.close()

    def checkpoint(self) -> None:
        """Write the WAL into the database file, so it holds no more than since now."""
        self._run("CHECKPOINT")

    def _note(self) -> None:
        """Note the commit count beside the file (compared at the next start)."""
        tmp = self._mark.with_name(self._mark.name + ".tmp")
        tmp.write_text(f"{self.commits}\n")
        tmp.replace(self._mark)

    # -- writes (ingest thread only) -----------------------------------------------------
    def _run(self, sql: str, params: list | None = None) -> list[tuple]:
        """Execute and fetch to the end (DuckDB wants every result finished)."""
        return self.con.execute(sql, params or []).fetchall()

    def begin(self) -> None:
        self._run("BEGIN TRANSACTION")

    def commit(self) -> None:
        """Commit an ingest transaction, counted in the file and noted beside it, so a
        file that lost committed transactions (a torn WAL, a restored backup) shows."""
        self._run("UPDATE collector_state SET value = ? WHERE key = 'commits'",
                  [self.commits + 1])
        self._run("COMMIT")
        self.commits += 1
        self._note()

    def rollback(self) -> None:
        self._run("ROLLBACK")

    def machine_owner(self, machine: str) -> str | None:
        rows = self._run("SELECT customer_id FROM machines WHERE machine_id = ?", [machine])
        return rows[0][0] if rows else None

    def insert_cycles(self, rows: list[tuple[str, str, wire.CycleSummary]],
                      now: float) -> list[str]:
        """Insert (customer, machine, summary) rows. Per row: "new"; "duplicate" when the
        collector already holds that cycle (same machine, start and event word, under
        this or another number: a replay, a new spool sending it again); "conflict" when
        it holds another cycle under the same (machine, seq): the new one goes to the
        ``quarantine`` table beside the stored one, nothing is overwritten."""
        status = ["new"] * len(rows)
        if not rows:
            return status
        seen: dict[tuple, int] = {}
        for i, (_, m, c) in enumerate(rows):          # repeats within the batch
            for k in ((m, "seq", c.seq), (m, "cycle", c.start, c.events)):
                j = seen.setdefault(k, i)
                if j != i and status[i] == "new":
                    same = rows[j][2].start == c.start and rows[j][2].events == c.events
                    status[i] = "duplicate" if same else "conflict"
        cand = [i for i, st in enumerate(status) if st == "new"]
        conflicts = [i for i, st in enumerate(status) if st == "conflict"]
        if cand:
            latest = self._latest_starts({rows[i][1] for i in cand})
            # starts are stored to the microsecond, so the latest read back may lie just
            # below the same start as sent: compare with a millisecond to spare
            old = [rows[i][2].start for i in cand
                   if rows[i][2].start <= latest[rows[i][1]] + _STORED_RESOLUTION]
            self._register_batch([rows[i] for i in cand])
            try:
                dup: set[int] = set()
                if old:     # the cycle already held? (zone maps keep this to the span)
                    dup = {int(r[0]) for r in self._run(
                        "SELECT b.i FROM _batch b JOIN (SELECT machine_id, started_at, "
                        "events FROM cycles WHERE started_at BETWEEN to_timestamp(?) AND "
                        "to_timestamp(?) AND machine_id IN (SELECT machine_id FROM _batch)) c "
                        "ON c.machine_id = b.machine_id AND c.started_at = "
                        "to_timestamp(b.start) AND c.events = b.events",
                        [min(old), max(old)])}
                put = self._run(
                    "INSERT INTO cycles (customer_id, machine_id, seq, kind, started_at, "
                    "ended_at, events, distance, load, fuel, edits, operator, received_at, "
                    "load_sd) SELECT customer_id, machine_id, seq, kind, "
                    "to_timestamp(start), to_timestamp(\"end\"), events, "
                    "CASE WHEN isnan(distance) THEN NULL ELSE distance END, "
                    "CASE WHEN isnan(load) THEN NULL ELSE load END, fuel, edits, operator, "
                    "to_timestamp(?), CASE WHEN isnan(load_sd) THEN NULL ELSE load_sd END "
                    "FROM _batch WHERE NOT list_contains(?, i) "
                    "ON CONFLICT DO NOTHING RETURNING machine_id, seq",
                    [now, sorted(dup)])
            finally:
                self.con.unregister("_batch")
            inserted = {(m, int(q)) for m, q in put}
            for i in cand:     # (a rolled-back batch leaves these high: only costs time)
                m, start = rows[i][1], rows[i][2].start
                if start > latest[m]:
                    latest[m] = start
            for k, i in enumerate(cand):
                m, c = rows[i][1], rows[i][2]
                if k in dup:
                    status[i] = "duplicate"
                elif (m, c.seq) not in inserted:     # the number holds another cycle
                    status[i] = "conflict"
                    conflicts.append(i)
        for i in conflicts:
            self._quarantine(*rows[i], now)
        return status

    def _latest_starts(self, machines: set[str]) -> dict[str, float]:
        """The latest cycle start held per machine (-inf for none), cached."""
        need = sorted(machines - self._latest.keys())
        if need:
            got = dict(self._run("SELECT machine_id, max(epoch(started_at)) FROM cycles "
                                 "WHERE machine_id IN (SELECT unnest(?)) GROUP BY 1", [need]))
            for m in need:
                self._latest[m] = float(got[m]) if got.get(m) is not None else -math.inf
        return self._latest

    def _register_batch(self, rows: list[tuple[str, str, wire.CycleSummary]]) -> None:
        cols = {
            "i": np.arange(len(rows), dtype=np.int64),
            "customer_id": np.array([r[0] for r in rows], dtype=object),
            "machine_id": np.array([r[1] for r in rows], dtype=object),
            "seq": np.array([r[2].seq for r in rows], dtype=np.int64),
            "kind": np.array([r[2].kind for r in rows], dtype=object),
            "start": np.array([r[2].start for r in rows], dtype=np.float64),
            "end": np.array([r[2].end for r in rows], dtype=np.float64),
            "events": np.array([r[2].events for r in rows], dtype=object),
            "distance": np.array([np.nan if r[2].distance is None else r[2].distance
                                  for r in rows]),
            "load": np.array([np.nan if r[2].load is None else r[2].load for r in rows]),
            "fuel": np.array([r[2].fuel for r in rows], dtype=np.float64),
            "edits": np.array([r[2].edits for r in rows], dtype=np.int32),
            "operator": np.array([r[2].operator for r in rows], dtype=object),
            "load_sd": np.array([np.nan if r[2].load_sd is None else r[2].load_sd
                                 for r in rows]),
        }
        self.con.register("_batch", cols)

    def _quarantine(self, customer: str, machine: str, c: wire.CycleSummary,
                    now: float) -> None:
        """Keep a summary whose number holds another cycle, beside the stored one (both
        as JSON objects of the summary's fields)."""
        held = self._run("SELECT seq, kind, epoch(started_at), epoch(ended_at), events, "
                         "distance, load, fuel, edits, operator, load_sd FROM cycles "
                         "WHERE machine_id = ? AND seq = ?", [machine, c.seq])
        stored = _json(wire.CycleSummary(*held[0])) if held else None
        received = _json(c)
        self._run("INSERT INTO quarantine SELECT to_timestamp(?), ?, ?, ?, ?, ?, ?, ? "
                  "WHERE NOT EXISTS (SELECT 1 FROM quarantine WHERE machine_id = ? "
                  "AND seq = ? AND received = ?)",
                  [now, customer, machine, c.seq,
                   "a summary with this number arrived with other content", stored,
                   received, wire.encode(wire.IngestBatch(wire.SCHEMA_VERSION, customer,
                                                          machine, [c])),
                   machine, c.seq, received])

    def machine_seq(self, machine: str) -> int:
        """The highest seq held for the machine (cycles or quarantine), -1 for none."""
        rows = self._run("SELECT max(m) FROM (SELECT max(seq) AS m FROM cycles WHERE "
                         "machine_id = ? UNION ALL SELECT max(seq) FROM quarantine WHERE "
                         "machine_id = ?)", [machine, machine])
        return -1 if rows[0][0] is None else int(rows[0][0])

    def missing(self, machine: str, ranges: list[tuple[int, int]]) -> list[tuple[int, int]]:
        """Of the inclusive seq ranges, those the collector does not hold, as ranges."""
        merged: list[list[int]] = []
        for a, b in sorted(r for r in ranges if r[0] <= r[1]):   # overlaps merged first,
            if merged and a <= merged[-1][1] + 1:                 # so the work is linear
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        ranges = [(a, b) for a, b in merged]
        if not ranges:
            return []
        lo, hi = ranges[0][0], ranges[-1][1]
        have = np.array(sorted(r[0] for r in self._run(
            "SELECT seq FROM cycles WHERE machine_id = ? AND seq BETWEEN ? AND ? UNION "
            "SELECT seq FROM quarantine WHERE machine_id = ? AND seq BETWEEN ? AND ?",
            [machine, lo, hi, machine, lo, hi])), dtype=np.int64)
        out: list[tuple[int, int]] = []
        for a, b in ranges:
            i, j = np.searchsorted(have, a), np.searchsorted(have, b, "right")
            cur = a
            for h in have[i:j]:
                if h > cur:
                    out.append((cur, int(h) - 1))
                cur = int(h) + 1
            if cur <= b:
                out.append((cur, b))
        return out

    def upsert_operating(self, rows: list[tuple[str, str, wire.OperatingHour]],
                         now: float) -> None:
        """Store (customer, machine, operating hour) rows; a later report of the same
        (machine, source, hour) replaces the earlier one."""
        if not rows:
            return
        cols = {
            "customer_id": np.array([r[0] for r in rows], dtype=object),
            "machine_id": np.array([r[1] for r in rows], dtype=object),
            "source": np.array([r[2].source for r in rows], dtype=object),
            "hour": np.array([r[2].hour for r in rows], dtype=np.float64),
            "logged_s": np.array([r[2].logged_s for r in rows], dtype=np.float64),
            "engine_s": np.array([r[2].engine_s for r in rows], dtype=np.float64),
            "fuel_l": np.array([r[2].fuel_l for r in rows], dtype=np.float64),
        }
        self.con.register("_ops", cols)
        try:
            self._run("INSERT OR REPLACE INTO operating SELECT customer_id, machine_id, source, "
                      "to_timestamp(hour), logged_s, engine_s, fuel_l, to_timestamp(?) "
                      "FROM _ops", [now])
        finally:
            self.con.unregister("_ops")

    def upsert_machine(self, h: wire.Hello, now: float) -> None:
        """Register a machine from its hello; an existing row keeps its customer, first
        sighting and time zone (set by the office, not by the agent)."""
        self._run(
            "INSERT INTO machines (machine_id, customer_id, model, max_load, software, "
            "first_seen, last_seen) VALUES (?, ?, ?, ?, ?, to_timestamp(?), to_timestamp(?)) "
            "ON CONFLICT (machine_id) DO UPDATE SET model = excluded.model, "
            "max_load = excluded.max_load, software = excluded.software, "
            "last_seen = excluded.last_seen",
            [h.machine, h.customer, h.model, h.max_load, h.software, now, now])

    def set_machine_tz(self, machine: str, tz: str) -> None:
        """Set a registered machine's time zone (its days in the views); ValueError for
        an unknown zone or machine."""
        from shared.ids import check_id
        check_id(machine, "machine id")
        check_zone(tz)
        if not self._run("SELECT 1 FROM machines WHERE machine_id = ?", [machine]):
            raise ValueError(f"no machine {machine!r} in the registry (it registers with "
                             "its first hello)")
        self._run("UPDATE machines SET tz = ? WHERE machine_id = ?", [tz, machine])

    def set_machine_field(self, machine: str, field: str, value: str | None) -> None:
        """Set (or, with None or "", clear) one of a registered machine's office-kept
        fields (MACHINE_FIELDS); ValueError for an unknown field, a bad value or machine."""
        from shared.ids import check_id
        check_id(machine, "machine id")
        value = check_machine_field(field, value)
        if not self._run("SELECT 1 FROM machines WHERE machine_id = ?", [machine]):
            raise ValueError(f"no machine {machine!r} in the registry (it registers with "
                             "its first hello)")
        self._run(f"UPDATE machines SET {field} = ? WHERE machine_id = ?", [value, machine])

    def reject(self, key: str, reason: str, payload: bytes, now: float) -> None:
        self.reject_many([(key, reason, payload)], now)

    def reject_many(self, items: list[tuple[str, str, bytes | Callable[[], bytes]]],
                    now: float) -> list[bool]:
        """Record rejections (key, reason, payload or a function making it), sampled:
        every one is counted in ``rejected_counts`` (per UTC minute and source, the key's
        customer/machine); only the first REJECT_SAMPLE per source and minute, and
        REJECT_SAMPLE_ALL in all, get a row in ``rejected``, with the payload cut to
        REJECT_PAYLOAD bytes. One multi-row INSERT for each table. Per item: whether
        it got its row in ``rejected``."""
        if not items:
            return []
        minute = int(now // 60) * 60
        if minute != self._rej_minute:
            self._rej_minute, self._rej_rows, self._rej_all = minute, {}, 0
        kept: list[bool] = []
        rows: list = []
        counts: dict[str, int] = {}
        for key, reason, payload in items:
            src = reject_source(key)
            if src not in self._rej_rows and len(self._rej_rows) >= REJECT_SOURCES:
                src = "(others)"
            n = self._rej_rows.get(src, 0)
            keep = n < REJECT_SAMPLE and self._rej_all < REJECT_SAMPLE_ALL
            if keep:
                self._rej_rows[src] = n + 1
                self._rej_all += 1
                data = payload() if callable(payload) else payload
                rows += [now, key[:256], reason[:1000], bytes(data[:REJECT_PAYLOAD])]
            else:
                self._rej_rows.setdefault(src, n)
            kept.append(keep)
            counts[src] = counts.get(src, 0) + 1
        if rows:
            self._run("INSERT INTO rejected VALUES "
                      + ", ".join(["(to_timestamp(?), ?, ?, ?)"] * (len(rows) // 4)), rows)
        params = [x for src, n in counts.items() for x in (minute, src, n)]
        self._run("INSERT INTO rejected_counts VALUES "
                  + ", ".join(["(to_timestamp(?), ?, ?)"] * len(counts))
                  + " ON CONFLICT (source, minute) DO UPDATE SET count = count + "
                    "excluded.count", params)
        return kept

    def presence(self, customer: str, machine: str, online: bool, now: float) -> None:
        self._run("INSERT INTO presence VALUES (?, ?, ?, to_timestamp(?))",
                  [customer, machine, online, now])

    # -- reads -----------------------------------------------------------------------------
    def query(self, sql: str, max_rows: int = 10000,
              con: duckdb.DuckDBPyConnection | None = None,
              timeout: float | None = None) -> wire.SqlResult:
        """A read-only query on the reader connection, or ``con`` (safe beside the ingest
        thread), stopped after ``timeout`` seconds (None: never)."""
        try:
            with self.rows(sql, max_rows, con=con, count_for=0.0, timeout=timeout) as rows:
                return rows.result()
        except QueryError as e:
            return wire.SqlResult(wire.SCHEMA_VERSION, [], [], [], error=str(e))

    def rows(self, sql: str, max_rows: int | None = None,
             con: duckdb.DuckDBPyConnection | None = None, **kw) -> Rows:
        """A read-only query (in a read-only transaction) on the reader connection, or on
        ``con`` (a worker's reader_cursor()), read in chunks (see Rows)."""
        return Rows(self.reader if con is None else con, sql, max_rows, read_only=True,
                    **kw)
