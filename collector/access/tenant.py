"""Tenant-isolated SQL: an analyst of customer C sees only C's rows and nothing else.

The query runs in a fresh in-memory DuckDB holding copies of C's rows only (cycles,
machines, presence, operating, tickets), with this release's views defined over them;
external access is switched off and the configuration locked before the query runs,
so it cannot read or write files, attach databases or load extensions. Statements
other than queries are refused; results are capped in rows, time and memory: the copy
may grow by at most ``memory`` bytes while the query runs (TENANT_MEMORY by default),
past which it spills at most TENANT_TEMP bytes to a directory of its own beside the
database (``<db>.tenant-tmp/``, removed when the query ends; never the working
directory), and past that fails with DuckDB's out-of-memory error: the collector is
untouched. A tenant of an in-memory database spills nothing.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import duckdb

from collector.query.guard import QueryError, check_read_only
from collector.query.rows import Rows
from collector.store.schema import table_ddl, table_names
from collector.usage.views import create_views
from shared import duck, wire
from shared.ids import id_problem

__all__ = ["tenant_query", "tenant_rows", "TENANT_TABLES", "TENANT_MEMORY", "TENANT_TEMP"]

TENANT_TABLES = ("cycles", "machines", "presence", "operating", "tickets")

#: bytes a tenant query may use beyond the copy of the customer's rows
TENANT_MEMORY = 1 << 30
#: bytes a tenant query may spill to disk once past its memory
TENANT_TEMP = 1 << 30

_queries = itertools.count()


def _spill_dir(source: duckdb.DuckDBPyConnection) -> str:
    """A directory of this query's own for DuckDB to spill into: under
    ``<db>.tenant-tmp/`` beside the source's database file ('' for an in-memory source:
    no spilling). DuckDB makes the last level and removes it when the box closes."""
    row = source.execute("SELECT path FROM duckdb_databases() "
                         "WHERE database_name = current_database()").fetchall()
    if not row or not row[0][0]:
        return ""
    base = Path(str(row[0][0]) + ".tenant-tmp")
    base.mkdir(mode=0o700, exist_ok=True)
    return str(base / f"q-{os.getpid()}-{next(_queries)}")


def tenant_query(source: duckdb.DuckDBPyConnection, customer: str, sql: str,
                 max_rows: int = 10000, timeout: float = 30.0,
                 memory: int = TENANT_MEMORY, temp: int = TENANT_TEMP) -> wire.SqlResult:
    """Run ``sql`` for ``customer`` on copies of its rows taken through ``source``."""
    try:
        with tenant_rows(source, customer, sql, max_rows, timeout, count_for=0.0,
                         memory=memory, temp=temp) as rows:
            return rows.result()
    except QueryError as e:
        return wire.SqlResult(wire.SCHEMA_VERSION, [], [], [], error=str(e))


@contextmanager
def tenant_rows(source: duckdb.DuckDBPyConnection, customer: str, sql: str,
                max_rows: int | None = None, timeout: float = 30.0,
                memory: int = TENANT_MEMORY, temp: int = TENANT_TEMP,
                **kw) -> Iterator[Rows]:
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
        spill = _spill_dir(source).replace("'", "''")
        box.execute(f"SET temp_directory = '{spill}'").fetchall()
        box.execute(f"SET max_temp_directory_size = '{int(temp)}B'").fetchall()
        box.execute("SET enable_external_access = false").fetchall()
        box.execute("SET lock_configuration = true").fetchall()
        with Rows(box, sql, max_rows, timeout=timeout, **kw) as rows:
            yield rows
    finally:
        box.close()
