"""Hive-partitioned Parquet of the fleet data, readable by any engine (DuckDB, Spark, Trino).

    OUT/cycles/customer_id=<c>/day=<YYYY-MM-DD>/data_0.parquet

``day`` is the UTC calendar day of the cycle's start (floored: strftime of the UTC wall
time), not the machine's local day of the views: setting a machine's time zone moves no
file between partitions. Each row carries ``local_day`` too, the calendar day of its
start in the machine's time zone (``machines.tz``; UTC where none is set), the day the
views count it on. Each export rewrites the partitions from the database, so
re-exporting is idempotent;
with several collectors sharing the key space, each exports its own customers into
the same tree (the partitions do not overlap).
"""

from __future__ import annotations

from pathlib import Path

import duckdb

__all__ = ["export_parquet"]


def export_parquet(con: duckdb.DuckDBPyConnection, out: str | Path) -> int:
    """Write the cycles table under ``out``; returns the number of rows written."""
    target = Path(out) / "cycles"
    target.mkdir(parents=True, exist_ok=True)
    t = str(target).replace("'", "''")
    n = con.execute("SELECT count(*) FROM cycles").fetchall()[0][0]
    has_tz = con.execute("SELECT count(*) FROM information_schema.columns WHERE "
                         "table_name = 'machines' AND column_name = 'tz'").fetchall()[0][0]
    zone = "coalesce(m.tz, 'UTC')" if has_tz else "'UTC'"
    con.execute(
        "COPY (SELECT c.*, strftime(c.started_at AT TIME ZONE 'UTC', '%Y-%m-%d') AS day, "
        f"CAST(timezone({zone}, c.started_at) AS DATE) AS local_day "
        "FROM cycles c LEFT JOIN machines m USING (machine_id)) "
        f"TO '{t}' (FORMAT parquet, PARTITION_BY (customer_id, day), "
        "OVERWRITE_OR_IGNORE true, FILENAME_PATTERN 'data_{i}')").fetchall()
    return int(n)
