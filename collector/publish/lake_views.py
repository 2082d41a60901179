"""What a lake says about itself: each table as a view over its files (the SQL
``open_lake`` runs, collector/publish/lake_read.py), and the two files every export
writes at the lake's root from the same definitions, for readers without this project:
``views.sql``, the tables' and the usage views' CREATE statements with paths relative
to the lake (plain DuckDB runs it in one go), and ``README.md`` (lake_readme.py).
"""

from __future__ import annotations

import functools
from pathlib import Path

from collector.publish.lake_files import LAKE_TABLES, _q, _write_atomic, pattern
from collector.publish.lake_readme import readme
from collector.store.schema import table_ddl
from collector.usage.views import view_statements
from shared import duck

__all__ = ["VIEWS_FILE", "README_FILE", "table_columns", "table_view_sql", "empty_select",
           "views_sql", "write_guide"]

VIEWS_FILE = "views.sql"
README_FILE = "README.md"
#: how the table views read a table's files: partition columns from the path, as text
#: (a customer named like a date stays text)
_SCAN = "hive_partitioning = true, hive_types_autocast = false"


@functools.cache
def table_columns(table: str) -> list[tuple[str, str]]:
    """``table``'s columns and types in this release's database (collector/store/schema.py)."""
    con = duck.connect()
    try:
        con.execute(table_ddl()[table]).fetchall()
        return [(r[0], r[1]) for r in con.execute(f"DESCRIBE {table}").fetchall()]
    finally:
        con.close()


def empty_select(columns: list[tuple[str, str]]) -> str:
    """SQL: no rows, with ``columns`` but customer_id (the path gives it): a table's
    empty file where the database has no such table."""
    return "SELECT " + ", ".join(f'CAST(NULL AS {t}) AS "{c}"' for c, t in columns
                                 if c != "customer_id") + " WHERE false"


def table_view_sql(table: str, files: str, found: set[str] | None = None) -> str:
    """SQL: the rows of ``table`` from its files (``files``: a quoted glob), with exactly
    the database's columns and types, the registry a machine's latest row. ``found``:
    the columns the files have, all of one shape (known from the manifests); None: any
    mix of shapes (a column no file has reads as NULL; every file's footer is read)."""
    want = table_columns(table)
    if found is None:
        none = ",\n    ".join(f'CAST(NULL AS {t}) AS "{c}"' for c, t in want)
        src = (f"(SELECT {none} WHERE false\n  UNION ALL BY NAME SELECT * FROM "
               f"read_parquet({files}, {_SCAN}, union_by_name = true))")
        sel = ",\n    ".join(f'CAST("{c}" AS {t}) AS "{c}"' for c, t in want)
    else:
        src = f"read_parquet({files}, {_SCAN}, union_by_name = false)"
        sel = ",\n    ".join(f'CAST("{c}" AS {t}) AS "{c}"' if c in found
                        else f'CAST(NULL AS {t}) AS "{c}"' for c, t in want)
    body = f"SELECT {sel}\nFROM {src}"
    if table == "machines":             # one row per machine: its latest
        body += (" QUALIFY row_number() OVER (PARTITION BY machine_id ORDER BY "
                 "last_seen DESC NULLS LAST, first_seen DESC NULLS LAST, "
                 "customer_id) = 1")
    return body


_HEADER = """\
-- The views of this lake, for any DuckDB: the tables (machines, operating, cycles,
-- tickets) as views over their Parquet files, then the usage views over them
-- (machine_profile and the rest), as `fleet-collector sql --lake` defines them.
-- README.md beside this file describes every table and view.
--
-- The paths are relative to the lake's folder. Run it from there:
--     cd LAKE && duckdb -cmd ".read views.sql"
-- or from anywhere, with the lake's folder as DuckDB's search path, e.g. in Python:
--     con = duckdb.connect()
--     con.execute("SET file_search_path = '/path/to/LAKE'")
--     con.execute(open("/path/to/LAKE/views.sql").read())
--     con.sql("SELECT * FROM machine_profile").show()
-- A relative path is resolved when a view is queried, so a database that keeps these
-- views reads the lake of the session's folder or search path; the lake may be moved.
-- Written by every export (the same text: rewritten only when a release changes it).
"""


def views_sql() -> str:
    """The text of the lake's views.sql: the table views over relative globs, then
    every usage view (``view_statements``), each statement ending in a semicolon."""
    stmts = [f"CREATE OR REPLACE VIEW {t} AS\n"
             + table_view_sql(t, _q(f"{t}/{pattern(t)}")) for t in LAKE_TABLES]
    stmts += view_statements()
    return _HEADER + "\n" + "".join(f"{s.strip()};\n\n" for s in stmts)


def write_guide(out: Path) -> None:
    """Write views.sql and README.md into the lake at ``out`` where they differ from
    this release's (an unchanged lake gets no write)."""
    for name, text in ((VIEWS_FILE, views_sql()), (README_FILE, readme())):
        path = out / name
        try:
            if path.read_text() == text:
                continue
        except (OSError, UnicodeDecodeError):
            pass
        _write_atomic(path, text)
