"""The SQL face of a running collector: read-only queries for ``fleet-collector sql``.

SQL results: one reply (SqlResult) with at most SqlQuery.max_rows rows (capped at a
million), or, when the query's selector carries ``?stream=CHUNK``, the whole result in
replies of CHUNK rows, each with the attachment {"part": i, "last": bool, "rows": rows
sent so far, "left_out": rows after max_rows (counted), "exact": bool}; the last part
carries the error if the query failed on the way. Bounded memory on both sides; the
requester checks the parts are contiguous and end with "last" (see
collector/query/remote.py).
"""

from __future__ import annotations

import json
import logging
import queue
import re
import threading
import time
from contextlib import AbstractContextManager
from typing import Any

import duckdb
import zenoh

from collector.access.tenant import TENANT_MEMORY, tenant_query, tenant_rows
from collector.publish.export import export_parquet
from collector.query.guard import QueryError
from collector.query.rows import Rows
from collector.store.db import Store
from shared import wire
from shared.ids import id_problem

__all__ = ["SqlFace", "SQL_TIMEOUT", "TENANT_TIMEOUT", "SQL_QUEUE"]

log = logging.getLogger("collector.serve")

#: the work item of a periodic Parquet export (in place of a query)
_EXPORT = object()

#: seconds a query may run at most, whatever the requester asks (serve --sql-timeout)
SQL_TIMEOUT = 600.0
#: ... and a tenant's (a customer's certificate, or --customer)
TENANT_TIMEOUT = 300.0
#: queries waiting for a worker; past that a query is answered "busy" at once
SQL_QUEUE = 16


class SqlFace:
    """Read-only SQL for ``fleet-collector sql`` (and the periodic Parquet export):
    ``workers`` threads, each on a connection of its own, so one long query does not
    hold the others; at most SQL_QUEUE queries wait, and a tenant has at most one query
    waiting or running. Each query runs in a read-only transaction, within the time cap
    and (tenants) the memory cap.

    The tenant comes from the key a query arrives on, which must be concrete (no
    wildcard: refused before anything else): ``<sql_key>/<customer>`` is the
    face of one customer (with TLS, the access control lets a customer's office
    certificate reach only its own), where ``SqlQuery.customer`` can only repeat it;
    on ``<sql_key>`` itself (the office, with the collector's certificate) it may name
    any customer or none."""

    def __init__(self, store: Store, sql_key: str, workers: int = 2,
                 timeout: float = SQL_TIMEOUT, tenant_memory: int | None = None) -> None:
        self.store, self.sql_key = store, sql_key
        self.timeout = timeout
        self.tenant_memory = TENANT_MEMORY if tenant_memory is None else tenant_memory
        self.session: Any = None     # the open Zenoh session (to see a requester leave)
        #: (query, tenant, when it arrived), or None to stop
        self.q: queue.Queue[tuple[Any, str | None, float] | None] = \
            queue.Queue(maxsize=SQL_QUEUE)
        self._lock = threading.Lock()
        self._tenants: set[str] = set()     # customers with a query waiting or running
        self.threads = [threading.Thread(target=self._work, args=(store.reader_cursor(),),
                                         name=f"sql-{i}", daemon=True)
                        for i in range(max(1, workers))]

    def start(self) -> None:
        for t in self.threads:
            t.start()

    def stop(self, timeout: float = 5.0) -> None:
        for _ in self.threads:
            self.q.put(None)
        for t in self.threads:
            t.join(timeout)

    def export(self, directory: str) -> None:
        self.q.put((_EXPORT, directory, time.monotonic()))

    @staticmethod
    def _refuse(query: Any, why: str, on_key: bool = True) -> None:
        """An error answer, then done: a reply on the query's key, or (``on_key`` false:
        a key expression is no key to answer on) an error reply."""
        res = wire.encode(wire.SqlResult(wire.SCHEMA_VERSION, [], [], [], error=why))
        try:
            if on_key:
                query.reply(query.key_expr, res)
            else:
                query.reply_err(res)
        finally:
            query.drop()

    def on_query(self, query: Any) -> None:
        key = str(query.key_expr)
        tenant = None
        if not wire.keys.concrete(key):
            # before any tenant is chosen: the access control passes a wildcard that
            # lies inside a customer's allowed key (fleet/collector/t$*/sql/acme)
            log.warning("sql: a query on the key expression %r refused", key[:200])
            self._refuse(query, "the SQL face answers on one concrete key "
                                "(<collector>/sql/<customer>), not a key expression",
                         on_key=False)
            return
        if key != self.sql_key:
            tenant = key.removeprefix(self.sql_key + "/")
            if tenant == key or id_problem(tenant, "customer") is not None:
                self._refuse(query, f"{key[:200]!r} is not {self.sql_key}/<customer>")
                return
            with self._lock:
                if tenant in self._tenants:
                    self._refuse(query, f"busy: a query of customer {tenant} is still "
                                        "running; one at a time")
                    return
                self._tenants.add(tenant)
        try:
            self.q.put_nowait((query, tenant, time.monotonic()))
        except queue.Full:
            self._done(tenant)
            log.warning("sql: %d queries waiting; one more refused", SQL_QUEUE)
            self._refuse(query, f"busy: {SQL_QUEUE} queries are waiting; try again later")

    def _done(self, tenant: str | None) -> None:
        if tenant is not None:
            with self._lock:
                self._tenants.discard(tenant)

    def _work(self, con: duckdb.DuckDBPyConnection) -> None:
        try:
            while True:
                item = self.q.get()
                if item is None:
                    return
                query, tenant, arrived = item
                if query is _EXPORT:
                    try:
                        n = export_parquet(con, str(tenant))
                        log.info("exported %d cycles to %s", n, tenant)
                    except Exception:
                        log.exception("export to %s failed", tenant)
                    continue
                try:
                    self._answer(con, query, tenant, arrived)
                except Exception:
                    log.exception("sql query failed")
                finally:
                    self._done(tenant)
                    query.drop()
        finally:
            con.close()

    def _answer(self, con: duckdb.DuckDBPyConnection, query: Any, tenant: str | None,
                arrived: float) -> None:
        """Answer one query within its time, counted from its arrival: a query that waited
        in the queue past the time its requester gives it is answered at once with an
        error and not run (its requester has given up: a storm of abandoned queries
        costs the queue's wait, not their run time)."""
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            msg = wire.decode(payload)
            if not isinstance(msg, wire.SqlQuery):
                raise wire.WireError("expected an sql message")
            customer = msg.customer
            if tenant is not None:
                if customer not in (None, tenant):
                    raise wire.WireError(f"this face is customer {tenant}'s; it cannot "
                                         f"query customer {customer}")
                customer = tenant
            cap = min(self.timeout, TENANT_TIMEOUT) if customer is not None else self.timeout
            timeout = min(max(msg.timeout, 0.1), cap) - (time.monotonic() - arrived)
            if timeout <= 0:
                raise wire.WireError(f"busy: the query waited {time.monotonic() - arrived:.0f}"
                                     " s for a worker, past its timeout; not run")
            chunk = query.parameters.get("stream")
            if chunk is not None:
                self._stream(con, query, msg, chunk, customer, timeout)
                return
            rows = max(1, min(msg.max_rows, 1_000_000))
            if customer is not None:
                res = tenant_query(con, customer, msg.sql, rows, timeout,
                                   memory=self.tenant_memory)
            else:
                res = self.store.query(msg.sql, rows, con=con, timeout=timeout)
        except wire.WireError as e:
            res = wire.SqlResult(wire.SCHEMA_VERSION, [], [], [], error=str(e))
        query.reply(query.key_expr, wire.encode(res))

    def _stream(self, con: duckdb.DuckDBPyConnection, query: Any, msg: wire.SqlQuery,
                chunk: str, customer: str | None, timeout: float) -> None:
        """The whole result (or its first max_rows rows) in parts of ``chunk`` rows."""
        try:
            size = min(max(int(chunk), 1), 100_000)
        except ValueError:
            size = 5000
        cap = msg.max_rows if msg.max_rows > 0 else None
        reader = query.parameters.get("reader")
        reader_key = f"{query.key_expr}/reader/{reader}" if reader and \
            _READER.match(reader) else None
        next_look = 0.0
        left = [False]

        def gone() -> bool:
            """The requester's liveliness token is gone: it stopped reading (`| head`) or
            gave up (asked at most every 0.5 s, first before the query runs)."""
            nonlocal next_look
            if reader_key is None or self.session is None or time.monotonic() < next_look:
                return left[0]
            next_look = time.monotonic() + 0.5
            try:
                left[0] = left[0] or not any(
                    r.ok is not None for r in
                    self.session.liveliness().get(reader_key, timeout=2))
            except zenoh.ZError:
                pass
            return left[0]
        part = 0
        sent = 0

        def reply(res: wire.SqlResult, last: bool, rows: Rows | None = None) -> None:
            nonlocal part
            meta = {"part": part, "last": last, "rows": sent,
                    "left_out": rows.left_out if rows else 0,
                    "exact": rows.exact if rows else True}
            query.reply(query.key_expr, wire.encode(res), attachment=json.dumps(meta).encode())
            part += 1

        ctx: AbstractContextManager[Rows]
        if gone():
            log.info("sql: the requester left before its query ran; not run")
            reply(wire.SqlResult(wire.SCHEMA_VERSION, [], [], [],
                                 error="not run: the requester had gone"), True)
            return
        try:
            if customer is not None:
                ctx = tenant_rows(con, customer, msg.sql, cap, timeout, chunk=size,
                                  count_for=timeout / 2, memory=self.tenant_memory,
                                  cancel=gone)
            else:
                ctx = self.store.rows(msg.sql, cap, con=con, chunk=size, timeout=timeout,
                                      count_for=timeout / 2, cancel=gone)
            with ctx as rows:
                for block in rows.chunks():
                    if gone():
                        log.info("sql: the requester left after %d rows; query stopped",
                                 sent)
                        return
                    sent += len(block)
                    reply(wire.SqlResult(wire.SCHEMA_VERSION, rows.columns, rows.types,
                                         block), False)
                reply(wire.SqlResult(wire.SCHEMA_VERSION, rows.columns, rows.types, [],
                                     truncated=rows.left_out > 0), True, rows)
        except QueryError as e:
            if left[0]:
                log.info("sql: the requester left after %d rows; query stopped", sent)
                return
            reply(wire.SqlResult(wire.SCHEMA_VERSION, [], [], [],
                                 error=f"{e} ({sent} rows sent before)" if sent else str(e)),
                  True)


_READER = re.compile(r"^[0-9a-f]{8,64}$")
