"""The Parquet export of a collector: its part of the lake (collector/publish/lake.py).

    OUT/cycles/customer_id=<c>/day=<YYYY-MM-DD>/<shard>.parquet
    OUT/operating/customer_id=<c>/day=<YYYY-MM-DD>/<shard>.parquet
    OUT/machines/customer_id=<c>/<shard>.parquet
    OUT/_manifests/<shard>.json

``day`` is the UTC calendar day of the cycle's start (floored: strftime of the UTC wall
time), not the machine's local day of the views: setting a machine's time zone moves no
file between partitions. Each cycle row carries ``local_day`` too, the calendar day of
its start in the machine's time zone (``machines.tz``; UTC where none is set), the day
the views count it on. An export writes only the partitions that changed since the
last one, so re-exporting is idempotent; with several collectors sharing the key space,
each exports its own files into the same tree.
"""

from __future__ import annotations

from pathlib import Path

import duckdb

from collector.publish.lake import ExportStats, export_lake

__all__ = ["export_parquet", "export_lake", "ExportStats"]


def export_parquet(con: duckdb.DuckDBPyConnection, out: str | Path) -> int:
    """Bring this database's part of the lake under ``out`` up to date; returns the
    number of cycles it holds."""
    return export_lake(con, out).rows("cycles")
