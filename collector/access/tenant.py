"""Tenant-isolated SQL: an analyst of customer C sees only C's rows and nothing else.

The query runs in a fresh in-memory DuckDB holding copies of C's rows only (cycles,
machines, presence, operating, tickets), with this release's views defined over them;
external access is switched off and the configuration locked before the query runs,
so it cannot read or write files, attach databases or load extensions. Statements
other than queries are refused; results are capped in rows, time and memory: the copy
may grow by at most ``memory`` bytes while the query runs (TENANT_MEMORY by default),
past which the query fails with DuckDB's out-of-memory error and the collector is
untouched.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import duckdb

from collector.query.guard import QueryError, check_read_only
from collector.query.rows import Rows
from collector.store.schema import table_ddl, table_names
from collector.usage.views import create_views
from shared import duck, wire
from shared.ids import id_problem

__all__ = ["tenant_query", "tenant_rows", "TENANT_TABLES"]

TENANT_TABLES = ("cycles", "machines", "presence", "operating", "tickets")

#: bytes a tenant query may use beyond the copy of the customer's rows
TENANT_MEMORY = 1 << 30


def tenant_query(source: duckdb.DuckDBPyConnection, customer: str, sql: str,
                 max_rows: int = 10000, timeout: float = 30.0,
                 memory: int = TENANT_MEMORY) -> wire.SqlResult:
    """Run ``sql`` for ``customer`` on copies of its rows taken through ``source``."""
    try:
        with tenant_rows(source, customer, sql, max_rows, timeout, count_for=0.0,
                         memory=memory) as rows:
            return rows.result()
    except QueryError as e:
        return wire.SqlResult(wire.SCHEMA_VERSION, [], [], [], error=str(e))


@contextmanager
def tenant_rows(source: duckdb.DuckDBPyConnection, customer: str, sql: str,
                max_rows: int | None = None, timeout: float = 30.0,
                memory: int = TENANT_MEMORY, **kw) -> Iterator[Rows]:
    """``sql`` for ``customer``, read in chunks (collector.query.rows.Rows) within ``timeout``
    seconds, fetching included; raises QueryError."""
    why = id_problem(customer, "customer")
    if why is not None:
        raise QueryError(why)
    box = duck.connect(":memory:")
    try:
        check_read_only(box, sql)
        have = table_names(source)
        for table in TENANT_TABLES:
            if table not in have:           # a file of an older collector: none of these
                box.execute(table_ddl()[table]).fetchall()
                continue
            cols = source.execute(f"SELECT * FROM {table} WHERE customer_id = ?",
                                  [customer]).fetchnumpy()
            schema = source.execute(f"DESCRIBE {table}").fetchall()
            box.register("_src", dict(cols))
            casts = ", ".join(f'CAST("{name}" AS {typ}) AS "{name}"' for name, typ, *_ in schema)
            box.execute(f"CREATE TABLE {table} AS SELECT {casts} FROM _src").fetchall()
            box.unregister("_src")
        create_views(box)
        held = box.execute("SELECT sum(memory_usage_bytes) FROM duckdb_memory()").fetchall()
        box.execute(f"SET memory_limit = '{int(held[0][0] or 0) + int(memory)}B'").fetchall()
        box.execute("SET enable_external_access = false").fetchall()
        box.execute("SET lock_configuration = true").fetchall()
        with Rows(box, sql, max_rows, timeout=timeout, **kw) as rows:
            yield rows
    finally:
        box.close()
