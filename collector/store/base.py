"""What every part of the Store stands on: its write connection."""

from __future__ import annotations

from typing import Any

import duckdb

__all__ = ["Connected", "held"]


def held(e: duckdb.IOException, db: object) -> bool:
    """Is this failure to open ``db`` another process's lock on it (a running collector)?
    Any other (not a database file, unreadable) is the user's to know, in one line:
    raised as UsageError."""
    from shared.errors import UsageError
    text = str(e)
    if "Could not set lock on file" in text:       # DuckDB's words for another's lock
        return True
    first = text.strip().splitlines()[0] if text.strip() else type(e).__name__
    raise UsageError(f"{db}: cannot be opened: {first.removeprefix('IO Error: ')}") from None


class Connected:
    """A DuckDB connection and the helper every write goes through."""

    con: duckdb.DuckDBPyConnection

    def _run(self, sql: str, params: list[Any] | None = None) -> list[tuple[Any, ...]]:
        """Execute and fetch to the end (DuckDB wants every result finished)."""
        return self.con.execute(sql, params or []).fetchall()
