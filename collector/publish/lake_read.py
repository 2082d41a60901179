"""Reading the lake (``fleet-collector sql --lake DIR``): its layout and the export that
writes it are collector/publish/lake.py's.

``open_lake``: each table becomes a view over its files with exactly the columns and
types of the DuckDB table (a column missing from older files reads as NULL, a table
missing from the lake as empty), the registry deduplicated across collectors (a
machine's latest row): the SQL the lake's views.sql carries (lake_views.py), here with
the lake's absolute path; then this release's views are defined over them unchanged,
over the internal day summaries and counts where the manifests prove them current.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import duckdb

from collector.access.tenant import tenant_rows
from collector.publish.lake_days import DAY_COLUMNS, DAYS, lake_cycle_days
from collector.publish.lake_dists import DIST_COLUMNS, DISTS, digests
from collector.publish.lake_files import (
    LAKE_TABLES,
    MANIFESTS,
    LakeError,
    _q,
    _read_manifest,
    empty_key,
    pattern,
    table_dir,
    table_files,
)
from collector.publish.lake_views import table_view_sql
from collector.query.rows import Rows
from collector.store.schema import table_ddl
from collector.usage.distributions import dist_from_counts
from collector.usage.views import create_views, machine_day_sql, machine_profile_sql
from shared import duck

__all__ = ["open_lake", "lake_rows"]


class _Disk:
    """The lake's Parquet files, per table as paths relative to its directory
    (``customer_id=<c>[/day=<d>]/<file>``), each table listed once (while opening)."""

    def __init__(self, lake: Path):
        self.lake = lake
        self._files: dict[str, set[str]] = {}

    def __call__(self, table: str) -> set[str]:
        # a directory gone or unreadable lists nothing: DuckDB's glob says so when it reads
        if table not in self._files:
            self._files[table] = table_files(self.lake, table)
        return self._files[table]


def _lake_files(disk: _Disk, table: str) -> str | None:
    """The glob of ``table``'s files, or None when the lake has none."""
    if not disk(table):
        return None
    return str(table_dir(disk.lake, table) / pattern(table))


def _manifests(path: str | Path) -> tuple[Path, list[dict]]:
    """The lake directory and its manifests (LakeError if it is none)."""
    lake = Path(path)
    if not lake.is_dir():
        raise LakeError(f"{path}: no such lake directory")
    if not any((lake / t).is_dir() for t in LAKE_TABLES) and not (lake / MANIFESTS).is_dir():
        raise LakeError(f"{path}: not a lake (no {', '.join(LAKE_TABLES)} or {MANIFESTS} "
                        "directory in it)")
    # a newer format is refused, not misread
    return lake, [_read_manifest(m) for m in sorted((lake / MANIFESTS).glob("*.json"))]


def _shape(disk: _Disk, table: str, manifests: list[dict]) -> set[str] | None:
    """The columns of ``table``'s files when the manifests list every one of them and
    agree on the columns and their types (None otherwise: the files must be asked, all
    of them)."""
    listed: set[str] = set()
    shapes = set()
    for m in manifests:
        t = m.get("tables", {}).get(table)
        if not isinstance(t, dict):
            continue
        parts = t.get("partitions", {})
        if not isinstance(parts, dict) or not all(
                isinstance(p, dict) and isinstance(p.get("files", []), list)
                for p in parts.values()):
            return None                 # not as an export writes it: ask the files
        shapes.add(tuple(tuple(c) for c in t.get("columns", [])))
        for part, p in parts.items():
            listed |= {f"{part}/{f}" for f in p.get("files", [])}
    if len(shapes) != 1:
        return None
    return {c[0] for c in next(iter(shapes))} if disk(table) <= listed else None


def _all_there(disk: _Disk, table: str, part: str, p: object) -> bool:
    """The manifest entry ``p`` of partition ``part`` lists files, all in the lake."""
    files = disk(table)
    return isinstance(p, dict) and all(isinstance(f, str) and f"{part}/{f}" in files
                                       for f in p.get("files", []))


def open_lake(path: str | Path, confine: bool = True) -> duckdb.DuckDBPyConnection:
    """An in-memory DuckDB whose tables are views over the lake at ``path``, with the
    columns and types of the collector's tables and this release's views over them.
    ``confine``: afterwards the connection reads no file outside the lake and its
    configuration is locked."""
    lake, manifests = _manifests(path)
    lake = lake.resolve()
    disk = _Disk(lake)
    con = duck.connect(":memory:")
    try:
        # every view binds the tables' scans again: read each file's footer once
        con.execute("SET parquet_metadata_cache = true").fetchall()
        for table, ddl in table_ddl().items():
            files = _lake_files(disk, table) if table in LAKE_TABLES else None
            if files is None:
                con.execute(ddl).fetchall()    # not in the lake (yet): an empty table
                continue
            # files of one shape (as the manifests say) need not all be opened to bind
            body = table_view_sql(table, _q(files), _shape(disk, table, manifests))
            con.execute(f"CREATE VIEW {table} AS {body}").fetchall()
        instead = {}
        if _summarised(disk, manifests):
            instead["machine_day"] = _use_days(con, lake)
        if _counted(disk, manifests):
            instead["machine_profile"] = _use_counts(con, lake)
        if instead and _manifests(path)[1] != manifests:
            instead = {}        # an export ran meanwhile: the cycles themselves
        create_views(con, instead=instead)
        if confine:
            con.execute(f"SET allowed_directories = [{_q(str(lake) + '/')}]").fetchall()
            con.execute("SET enable_external_access = false").fetchall()
            con.execute("SET lock_configuration = true").fetchall()
    except duckdb.Error as e:
        con.close()
        raise LakeError(f"{path}: cannot read the lake: {e}") from None
    except BaseException:
        con.close()
        raise
    return con


def _beside_cycles(disk: _Disk, manifests: list[dict],
                   table: str) -> list[tuple[dict, dict]] | None:
    """Per manifest, its cycles partitions and its partitions of ``table`` (the day
    summaries or the counts); None unless the lake has files of ``table``, every cycles
    and ``table`` file of the lake is listed in a manifest of one shape, and every
    cycles file listed is there."""
    if not disk(table) or \
            _shape(disk, "cycles", manifests) is None or _shape(disk, table, manifests) is None:
        return None
    pairs = []
    for m in manifests:
        tables = m.get("tables", {})
        cycles = {k: p for k, p in tables.get("cycles", {}).get("partitions", {}).items()
                  if k != empty_key("cycles")}     # an empty file: no cycles to sum
        if not all(_all_there(disk, "cycles", k, p) for k, p in cycles.items()):
            return None
        pairs.append((cycles, tables.get(table, {}).get("partitions", {})))
    return pairs


def _summarised(disk: _Disk, manifests: list[dict]) -> bool:
    """Each customer's cycles in each manifest have their day summaries (lake_days.py),
    of those very cycles (an older collector's, or one whose export stopped between the
    two, have not)."""
    return _per_customer(disk, manifests, DAYS, "cycles")


def _use_days(con: duckdb.DuckDBPyConnection, lake: Path) -> str:
    """The view of the cycles' day summaries, and machine_day over them instead of
    every cycle (its SQL)."""
    cols = ", ".join(f'CAST("{c}" AS {t}) AS "{c}"'
                     for c, t in [("customer_id", "VARCHAR"), *DAY_COLUMNS])
    body = (f"SELECT {cols} FROM read_parquet({_q(str(table_dir(lake, DAYS) / pattern(DAYS)))}, "
            "hive_partitioning = true, hive_types_autocast = false)")
    con.execute(f"CREATE VIEW {DAYS} AS {body}").fetchall()
    return machine_day_sql(lake_cycle_days())


def _counted(disk: _Disk, manifests: list[dict]) -> bool:
    """Each customer's cycles in each manifest have their counts (lake_dists.py), of
    those very cycles."""
    return _per_customer(disk, manifests, DISTS, "hash")


def _per_customer(disk: _Disk, manifests: list[dict], table: str, key: str) -> bool:
    """Each manifest has a file of ``table`` for each customer of its cycles, all there,
    whose entry's ``key`` is the fingerprint (``digests``) of that customer's cycles."""
    pairs = _beside_cycles(disk, manifests, table)
    if pairs is None:
        return False
    for cycles, entries in pairs:
        want = digests((k, p.get("hash")) for k, p in cycles.items())
        if set(entries) != set(want) or not all(
                _all_there(disk, table, c, p) and p.get(key) == want[c]
                for c, p in entries.items()):
            return False
    return True


def _use_counts(con: duckdb.DuckDBPyConnection, lake: Path) -> str:
    """The view of the customers' counts, and machine_profile with its distributions
    from them instead of every loading cycle (its SQL)."""
    cols = ", ".join(f'CAST("{c}" AS {t}) AS "{c}"'
                     for c, t in [("customer_id", "VARCHAR"), *DIST_COLUMNS])
    body = (f"SELECT {cols} FROM read_parquet({_q(str(table_dir(lake, DISTS) / pattern(DISTS)))}, "
            "hive_partitioning = true, hive_types_autocast = false)")
    con.execute(f"CREATE VIEW {DISTS} AS {body}").fetchall()
    return machine_profile_sql(dist_from_counts(DISTS))


@contextmanager
def lake_rows(path: str | Path, sql: str, max_rows: int | None = None,
              timeout: float = 30.0, customer: str | None = None,
              count_for: float | None = None) -> Iterator:
    """A read-only query's rows over the lake, as ``collector.query.run.open_rows`` gives them
    over a database file; with ``customer``, only that customer's rows (the tenant
    sandbox of collector/access/tenant.py, on copies of its rows)."""
    if count_for is None:
        count_for = timeout / 2
    con = open_lake(path)
    try:
        if customer is not None:
            with tenant_rows(con, customer, sql, max_rows, timeout,
                             count_for=count_for) as rows:
                yield rows
        else:
            with Rows(con, sql, max_rows, count_for=count_for) as rows:
                yield rows
    finally:
        con.close()
