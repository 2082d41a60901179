"""What the database gives the lake: its lake name (the shard), its tables and their
columns, and the SELECT whose rows go into each table's files, with the UTC day and,
for cycles, the local day the views count them on (collector/publish/lake.py writes
them)."""

from __future__ import annotations

import duckdb

from collector.publish.lake_files import LAKE_TABLES, LakeError
from collector.store.schema import SHARD_KEY
from collector.usage.views import local_day
from collector.usage.zone_hours import local_day_by_hour, zone_hour

__all__ = ["shard_of", "columns_of", "tables_of", "source_select", "zoned", "part_key"]


def shard_of(con: duckdb.DuckDBPyConnection) -> str:
    """The lake name of the database behind ``con`` (12 hex digits)."""
    try:
        rows = con.execute("SELECT value FROM collector_state WHERE key = ?",
                           [SHARD_KEY]).fetchall()
    except duckdb.CatalogException:
        rows = []
    if not rows:
        raise LakeError("the database has no lake name yet: open it once with this release "
                        "(fleet-collector export or serve do)")
    return f"{int(rows[0][0]) & (2**48 - 1):012x}"


def columns_of(con: duckdb.DuckDBPyConnection, table: str) -> list[tuple[str, str]]:
    return [(r[0], r[1]) for r in con.execute(f"DESCRIBE {table}").fetchall()]


def tables_of(con: duckdb.DuckDBPyConnection) -> set[str]:
    return {r[0] for r in con.execute(
        "SELECT table_name FROM information_schema.tables").fetchall()}


def source_select(con: duckdb.DuckDBPyConnection, table: str, have: set[str],
            zones: str | None = None) -> tuple[str, list[str]]:
    """The SELECT whose rows go into ``table``'s files (its columns, ``day`` where it is
    partitioned by day, ``local_day`` for cycles), and the partition columns. Days are
    floored from the epoch seconds (the UTC day, as strftime of the UTC wall time gives
    it, at a fraction of the cost), local days as the views compute them, with
    ``zones`` (the cycles: a table of ``zone_hours_sql``) from its offsets."""
    cols = [c for c, _ in columns_of(con, table)]
    sel = ", ".join(f't."{c}"' for c in cols)
    when = LAKE_TABLES[table]
    join = ""
    parts = ["customer_id"]
    if when is not None:
        sel += f", DATE '1970-01-01' + CAST(floor(epoch(t.{when}) / 86400) AS INTEGER) AS day"
        parts.append("day")
    if table == "cycles":
        # the local calendar day the views count the cycle on (machines.tz; UTC: none)
        zone = "m.tz" if zoned(con, have) else "CAST(NULL AS VARCHAR)"
        if "machines" in have:
            join = " LEFT JOIN machines m USING (machine_id)"
        day = local_day("t.started_at", zone)
        if zones is not None:
            join += (f" LEFT JOIN {zones} z ON z.tz = m.tz AND "
                     f"z.h = {zone_hour('t.started_at')}")
            day = local_day_by_hour("t.started_at", zone, "z")
        sel += f", DATE '1970-01-01' + {day} AS local_day"
        # for the day summaries (lake_days.py): the zone, a load_sd a file before schema
        # 4 lacks
        sel += f", {zone} AS zone" + ("" if "load_sd" in cols else
                                      ", CAST(NULL AS DOUBLE) AS load_sd")
    return f"SELECT {sel} FROM {table} t{join}", parts


def zoned(con: duckdb.DuckDBPyConnection, have: set[str]) -> bool:
    """The registry gives the machines' time zones (``machines.tz``)."""
    return "machines" in have and "tz" in {c for c, _ in columns_of(con, "machines")}


def part_key(parts: list[str], values: tuple) -> str:
    """A partition's directory, e.g. customer_id=acme/day=2026-03-02."""
    return "/".join(f"{p}={v}" for p, v in zip(parts, values, strict=True))
