"""Every DuckDB connection the project opens, opened one way: no extension installed or
loaded behind the user's back.

DuckDB by default installs a known extension from the network the first time a query
needs it (``SELECT * FROM 'https://...'`` fetches httpfs) and loads installed ones on
demand. A query the office runs, or a log the agent reads, must not reach the network or
load code nobody chose: both are off. What the project uses (parquet, json, icu,
core_functions) is linked into the Python wheel and needs neither. A query that needs
another extension fails with DuckDB's own message naming it (``INSTALL``/``LOAD`` it by
hand, in your own DuckDB, if you mean to).
"""

from __future__ import annotations

import duckdb

__all__ = ["OFFLINE", "connect"]

#: the settings every connection gets (DuckDB's names)
OFFLINE = {"autoinstall_known_extensions": False, "autoload_known_extensions": False}


def connect(database: str = ":memory:", read_only: bool = False) -> duckdb.DuckDBPyConnection:
    """duckdb.connect with OFFLINE (a file opened twice in one process must be opened
    with the same settings both times: open it through here every time)."""
    return duckdb.connect(database, read_only=read_only, config=dict(OFFLINE))
