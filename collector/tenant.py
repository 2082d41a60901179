"""Tenant-isolated SQL: an analyst of customer C sees only C's rows and nothing else.

The query runs in a fresh in-memory DuckDB holding copies of C's rows only (cycles,
machines, presence), with this release's views defined over them; external access is
switched off and the configuration locked before the query runs, so it cannot read or
write files, attach databases or load extensions. Statements other than queries are
refused; results are capped in rows and time.
"""

from __future__ import annotations

import re
import threading

import duckdb

from collector.store import ReadOnlyError, _plain, check_read_only
from shared import wire

__all__ = ["tenant_query", "TENANT_TABLES"]

TENANT_TABLES = ("cycles", "machines", "presence", "operating")
_CUSTOMER = re.compile(r"^[A-Za-z0-9_.\-]{1,128}$")


def tenant_query(source: duckdb.DuckDBPyConnection, customer: str, sql: str,
                 max_rows: int = 10000, timeout: float = 30.0) -> wire.SqlResult:
    """Run ``sql`` for ``customer`` on copies of its rows taken through ``source``."""
    def fail(msg: str) -> wire.SqlResult:
        return wire.SqlResult(wire.SCHEMA_VERSION, [], [], [], error=msg)

    if not _CUSTOMER.match(customer):
        return fail(f"customer id {customer!r} is not a valid key chunk")
    box = duckdb.connect(":memory:")
    try:
        try:
            check_read_only(box, sql)
        except ReadOnlyError as e:
            return fail(str(e))
        from collector.store import table_ddl, table_names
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
        from collector.views import create_views
        create_views(box)
        box.execute("SET enable_external_access = false").fetchall()
        box.execute("SET lock_configuration = true").fetchall()
        timer = threading.Timer(timeout, box.interrupt)
        timer.start()
        try:
            rel = box.execute(sql)
            desc = rel.description or []
            rows = rel.fetchmany(max_rows + 1)
        except duckdb.InterruptException:
            return fail(f"query stopped after the {timeout:g} s limit")
        except duckdb.Error as e:
            return fail(str(e))
        finally:
            timer.cancel()
        return wire.SqlResult(wire.SCHEMA_VERSION, [d[0] for d in desc],
                              [str(d[1]) for d in desc],
                              [[_plain(v) for v in r] for r in rows[:max_rows]],
                              truncated=len(rows) > max_rows)
    finally:
        box.close()
