"""A query's result read in chunks of plain values (what msgpack carries)."""

from __future__ import annotations

import datetime as dt
import decimal
import math
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import duckdb

from collector.query.guard import QueryError, check_read_only, one_line
from shared import wire

#: seconds between two looks whether a query's requester is still there
CANCEL_EVERY = 0.5

__all__ = ["Rows", "plain"]


def plain(x: Any) -> Any:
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
        return [plain(v) for v in x]
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    return str(x)



class Rows:
    """A query's result read in chunks of plain values, in memory bounded by the chunk
    size whatever the result's size. At most ``max_rows`` rows (None: all) come out of
    ``chunks()``; the rows after them are counted, not kept, for up to ``count_for``
    seconds: afterwards ``left_out`` says how many (at least, unless ``exact``).
    ``timeout`` (seconds, None: none) interrupts the whole query, fetching included;
    so does ``cancel`` (asked every CANCEL_EVERY s while the query is open) returning
    True: its requester has gone.
    ``read_only``: the query runs in a read-only transaction (rolled back at ``close``),
    so even a statement the check let through cannot write to the database."""

    def __init__(self, con: duckdb.DuckDBPyConnection, sql: str,
                 max_rows: int | None = None, chunk: int = 2048,
                 timeout: float | None = None, count_for: float = 30.0,
                 read_only: bool = False,
                 cancel: Callable[[], bool] | None = None) -> None:
        check_read_only(con, sql)
        self.max_rows, self.chunk, self.count_for = max_rows, max(1, chunk), count_for
        self.timeout = timeout
        self.shown = 0
        self.left_out = 0
        self.exact = True
        self._stop = threading.Event()
        self._cancelled = False
        self._watcher: threading.Thread | None = None
        self._con = con
        self._txn = False
        if read_only:
            con.execute("BEGIN TRANSACTION READ ONLY").fetchall()
            self._txn = True
        if timeout is not None or cancel is not None:
            self._watcher = threading.Thread(target=self._watch, args=(timeout, cancel),
                                             name="sql-watch", daemon=True)
            self._watcher.start()
        try:
            self._rel = con.execute(sql)
        except duckdb.Error as e:
            self.close()
            raise self._error(e) from None
        desc = self._rel.description or []
        self.columns = [d[0] for d in desc]
        self.types = [str(d[1]) for d in desc]

    def _watch(self, timeout: float | None, cancel: Callable[[], bool] | None) -> None:
        """Interrupt the query at its time limit, or once ``cancel`` says so."""
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            step = CANCEL_EVERY if cancel is not None else float("inf")
            if end is not None:
                step = min(step, end - time.monotonic())
            if self._stop.wait(max(step, 0.0)):
                return
            if end is not None and time.monotonic() >= end:
                break
            if cancel is not None and cancel():
                self._cancelled = True
                break
        if not self._stop.is_set():
            self._con.interrupt()

    def _error(self, e: duckdb.Error) -> QueryError:
        if isinstance(e, duckdb.InterruptException) and self._cancelled:
            return QueryError("query stopped: its requester has gone")
        if isinstance(e, duckdb.InterruptException) and self.timeout is not None:
            return QueryError(f"query stopped after the {round(self.timeout, 1):g} s limit")
        return QueryError(one_line(e))

    def close(self) -> None:
        self._stop.set()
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
                yield [[plain(v) for v in r] for r in rows]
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

