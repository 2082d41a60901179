"""Running a user's read-only query: on the database file directly, or through the
running collector that holds it; one customer's rows only with ``customer``."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import duckdb

from collector.access.tenant import tenant_rows
from collector.ingest.sidecar import sidecar_path
from collector.query.guard import QueryError
from collector.query.remote import CollectorRows, cert_customer
from collector.query.rows import Rows
from collector.store.base import held
from collector.usage.views import create_views
from shared import duck, wire
from shared.errors import UsageError

__all__ = ["open_rows", "run_sql", "complete", "open_read_only", "Query", "ResultRows"]

#: a query function of the office commands: SQL in, all its rows out
Query = Callable[[str], wire.SqlResult]
#: a result read in chunks: on the file, or through the running collector
ResultRows = Rows | CollectorRows


def open_read_only(db: str | Path, views: bool = True) -> duckdb.DuckDBPyConnection | None:
    """The database file opened read-only, with this release's views (temporary ones,
    so a file written by an older collector reads with today's definitions; ``views``
    False: none, for a tenant's copy, which defines its own); None when a running
    collector holds the file."""
    try:
        con = duck.connect(str(db), read_only=True)
    except duckdb.IOException as e:
        if held(e, db):                # a running collector's lock: ask it
            return None
        raise
    if not views:
        return con
    try:
        create_views(con, temp=True)
    except duckdb.Error:
        pass                           # a file without the tables: queries will say so
    return con


@contextmanager
def open_rows(db: str, sql: str, max_rows: int | None = None, timeout: float = 30.0,
              customer: str | None = None, count_for: float | None = None,
              cert: str | None = None) -> Iterator[ResultRows]:
    """A read-only query's rows, read in chunks (``chunks()``; then ``left_out`` rows
    after ``max_rows`` were counted, ``exact`` or at least): on the file directly, or
    through the running collector. With ``customer``, the query sees only that
    customer's rows (collector/access/tenant.py). With ``cert`` (a customer's office
    certificate), only through the running collector, as that customer. Rows left out
    are counted for up to ``count_for`` seconds (default: half the timeout). Raises
    QueryError."""
    if count_for is None:
        count_for = timeout / 2
    if not Path(db).exists():
        raise UsageError(f"{db}: no such database")
    if cert is not None:
        customer = cert_customer(cert, customer)
        if not sidecar_path(db).exists():
            raise UsageError(f"--cert: a customer's certificate queries through the running "
                             f"collector, and none holds {db}")
        con = None
    else:
        # None: a running collector holds the file
        con = open_read_only(db, views=customer is None)
    if con is None:
        with CollectorRows(db, sql, max_rows, timeout, customer, cert) as rows:
            yield rows
        return
    try:
        if customer is not None:
            with tenant_rows(con, customer, sql, max_rows, timeout,
                             count_for=count_for) as rows:
                yield rows
            return
        with Rows(con, sql, max_rows, count_for=count_for) as rows:
            yield rows
    finally:
        con.close()


def run_sql(db: str, sql: str, max_rows: int = 10000, timeout: float = 30.0,
            customer: str | None = None, cert: str | None = None) -> wire.SqlResult:
    """Run a read-only query, all its rows at once (at most ``max_rows``; ``truncated``
    says if there were more): on the file directly, or through the running collector.
    With ``customer``, the query sees only that customer's rows
    (collector/access/tenant.py)."""
    try:
        with open_rows(db, sql, max_rows, timeout, customer, count_for=0.0,
                       cert=cert) as rows:
            return rows.result()
    except QueryError as e:
        return wire.SqlResult(wire.SCHEMA_VERSION, [], [], [], error=str(e))


def complete(db: str, max_rows: int, timeout: float, customer: str | None = None,
             cert: str | None = None) -> Query:
    """A query function for the office commands: all rows of a query, or an error if
    there are more than ``max_rows`` (a report on part of the data would mislead).
    With ``cert``, as that customer's office (through the running collector)."""
    if cert is not None:                  # the certificate read once, not per query
        customer = cert_customer(cert, customer)

    def query(sql: str) -> wire.SqlResult:
        res = run_sql(db, sql, max_rows, timeout, customer, cert)
        if res.truncated:
            raise UsageError(f"{db}: a query of this command gave more than {max_rows} rows; "
                             "narrow it (e.g. --customer) or split the database")
        return res
    return query
