"""What every part of the Store stands on: its write connection."""

from __future__ import annotations

from typing import Any

import duckdb

__all__ = ["Connected"]


class Connected:
    """A DuckDB connection and the helper every write goes through."""

    con: duckdb.DuckDBPyConnection

    def _run(self, sql: str, params: list[Any] | None = None) -> list[tuple[Any, ...]]:
        """Execute and fetch to the end (DuckDB wants every result finished)."""
        return self.con.execute(sql, params or []).fetchall()
