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
from collections.abc import Iterator
from pathlib import Path

import duckdb
import numpy as np

from shared import wire

__all__ = ["Store", "SCHEMA", "QueryError", "ReadOnlyError", "Rows", "check_read_only",
           "table_ddl", "table_names"]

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
    PRIMARY KEY (machine_id, seq)
);
CREATE TABLE IF NOT EXISTS machines (
    machine_id  VARCHAR PRIMARY KEY,
    customer_id VARCHAR NOT NULL,
    model       VARCHAR,
    max_load    DOUBLE,
    software    VARCHAR,
    first_seen  TIMESTAMPTZ,
    last_seen   TIMESTAMPTZ
);
CREATE TABLE IF NOT EXISTS rejected (
    received_at TIMESTAMPTZ NOT NULL,
    key         VARCHAR,
    reason      VARCHAR NOT NULL,
    payload     BLOB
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
CREATE TABLE IF NOT EXISTS presence (
    customer_id VARCHAR,
    machine_id  VARCHAR,
    online      BOOLEAN,
    seen_at     TIMESTAMPTZ
);
"""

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


_READ_TYPES = {"SELECT", "EXPLAIN"}


class QueryError(ValueError):
    """A query that cannot run or stopped: its message is for the user."""


class ReadOnlyError(QueryError):
    """A statement that would write, or is not a query."""


_LEADING_COMMENT = re.compile(r"\s*(--[^\n]*(\n|$)|/\*.*?\*/)", re.S)
_EXPLAIN = re.compile(r"\s*EXPLAIN\b(\s+ANALY[SZ]E\b)?\s*(\([^()]*\))?", re.I)


def _explained(text: str) -> str | None:
    """The statement an EXPLAIN statement explains, or None if it cannot be told."""
    while m := _LEADING_COMMENT.match(text):
        text = text[m.end():]
    m = _EXPLAIN.match(text)
    return text[m.end():] if m else None


def check_read_only(con: duckdb.DuckDBPyConnection, sql: str) -> None:
    """Only queries: SELECT, and EXPLAIN of a SELECT (EXPLAIN ANALYZE runs what it
    explains, so an EXPLAIN ANALYZE DELETE would delete)."""
    try:
        stmts = con.extract_statements(sql)
    except duckdb.Error as e:
        raise ReadOnlyError(f"cannot parse: {e}") from None
    if not stmts:
        raise ReadOnlyError("no statement")
    for s in stmts:
        name = str(s.type).rsplit(".", 1)[-1]
        if name not in _READ_TYPES:
            raise ReadOnlyError(f"only queries are allowed here, not {name}")
        if name == "EXPLAIN":
            inner = _explained(s.query)
            if inner is None:
                raise ReadOnlyError("only EXPLAIN of a query is allowed here")
            try:
                check_read_only(con, inner)
            except ReadOnlyError as e:
                raise ReadOnlyError(f"EXPLAIN: {e}") from None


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


class Rows:
    """A query's result read in chunks of plain values, in memory bounded by the chunk
    size whatever the result's size. At most ``max_rows`` rows (None: all) come out of
    ``chunks()``; the rows after them are counted, not kept, for up to ``count_for``
    seconds: afterwards ``left_out`` says how many (at least, unless ``exact``).
    ``timeout`` (seconds, None: none) interrupts the whole query, fetching included."""

    def __init__(self, con: duckdb.DuckDBPyConnection, sql: str,
                 max_rows: int | None = None, chunk: int = 2048,
                 timeout: float | None = None, count_for: float = 30.0) -> None:
        check_read_only(con, sql)
        self.max_rows, self.chunk, self.count_for = max_rows, max(1, chunk), count_for
        self.timeout = timeout
        self.shown = 0
        self.left_out = 0
        self.exact = True
        self._timer = None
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
        self.con = duckdb.connect(str(self.path))
        self.con.execute(SCHEMA).fetchall()
        from collector.views import create_views
        create_views(self.con)
        # the SQL face's own connection to the same database, used by one thread only
        self.reader = self.con.cursor()

    def close(self) -> None:
        try:
            self.reader.close()
            self.con.execute("CHECKPOINT").fetchall()
        finally:
            self.con.close()

    # -- writes (ingest thread only) -----------------------------------------------------
    def _run(self, sql: str, params: list | None = None) -> list[tuple]:
        """Execute and fetch to the end (DuckDB wants every result finished)."""
        return self.con.execute(sql, params or []).fetchall()

    def begin(self) -> None:
        self._run("BEGIN TRANSACTION")

    def commit(self) -> None:
        self._run("COMMIT")

    def rollback(self) -> None:
        self._run("ROLLBACK")

    def machine_owner(self, machine: str) -> str | None:
        rows = self._run("SELECT customer_id FROM machines WHERE machine_id = ?", [machine])
        return rows[0][0] if rows else None

    def insert_cycles(self, rows: list[tuple[str, str, wire.CycleSummary]], now: float) -> int:
        """Insert (customer, machine, summary) rows; returns how many were new."""
        if not rows:
            return 0
        cols = {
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
        }
        self.con.register("_batch", cols)
        try:
            n = self._run(
                "INSERT INTO cycles SELECT customer_id, machine_id, seq, kind, "
                "to_timestamp(start), to_timestamp(\"end\"), events, "
                "CASE WHEN isnan(distance) THEN NULL ELSE distance END, "
                "CASE WHEN isnan(load) THEN NULL ELSE load END, fuel, edits, operator, "
                "to_timestamp(?) FROM _batch ON CONFLICT DO NOTHING", [now])[0][0]
        finally:
            self.con.unregister("_batch")
        return int(n)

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
        self._run(
            "INSERT INTO machines VALUES (?, ?, ?, ?, ?, to_timestamp(?), to_timestamp(?)) "
            "ON CONFLICT (machine_id) DO UPDATE SET model = excluded.model, "
            "max_load = excluded.max_load, software = excluded.software, "
            "last_seen = excluded.last_seen",
            [h.machine, h.customer, h.model, h.max_load, h.software, now, now])

    def reject(self, key: str, reason: str, payload: bytes, now: float) -> None:
        self._run("INSERT INTO rejected VALUES (to_timestamp(?), ?, ?, ?)",
                  [now, key, reason[:1000], payload[:65536]])

    def presence(self, customer: str, machine: str, online: bool, now: float) -> None:
        self._run("INSERT INTO presence VALUES (?, ?, ?, to_timestamp(?))",
                  [customer, machine, online, now])

    # -- reads -----------------------------------------------------------------------------
    def query(self, sql: str, max_rows: int = 10000) -> wire.SqlResult:
        """A read-only query on the reader connection (safe beside the ingest thread)."""
        try:
            with self.rows(sql, max_rows, count_for=0.0) as rows:
                return rows.result()
        except QueryError as e:
            return wire.SqlResult(wire.SCHEMA_VERSION, [], [], [], error=str(e))

    def rows(self, sql: str, max_rows: int | None = None, **kw) -> Rows:
        """A read-only query on the reader connection, read in chunks (see Rows)."""
        return Rows(self.reader, sql, max_rows, **kw)
