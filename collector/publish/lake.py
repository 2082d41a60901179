"""The lake: the tables the views need, as hive-partitioned Parquet that any engine reads
(DuckDB, Spark, Trino), written incrementally by one or more collectors, and the views
over it (``fleet-collector sql --lake DIR``).

Layout (one file per partition and collector; ``day`` is the UTC day of the row's time)::

    DIR/machines/customer_id=<c>/<shard>.parquet
    DIR/operating/customer_id=<c>/day=<YYYY-MM-DD>/<shard>.parquet     (by ``hour``)
    DIR/cycles/customer_id=<c>/day=<YYYY-MM-DD>/<shard>.parquet        (by ``started_at``)
    DIR/tickets/customer_id=<c>/day=<YYYY-MM-DD>/<shard>.parquet       (by ``weighed_at``)
    DIR/_internal/cycle_days/customer_id=<c>/<shard>.parquet           (lake_days.py)
    DIR/_internal/cycle_dists/customer_id=<c>/<shard>.parquet          (lake_dists.py)
    DIR/_manifests/<shard>.json
    DIR/views.sql, DIR/README.md                                       (lake_views.py)

``<shard>`` names the collector database the rows come from (an id kept in its
``collector_state``), so several collectors write into one lake side by side, never
into each other's files. The manifest lists, per table and partition, the file, its
rows and a fingerprint of its content (the sum of the rows' hashes): an export writes
only the partitions whose fingerprint changed (new cycles, an operating hour replaced by
a later report, a machine's time zone set), removes those that are gone, and writes
nothing when nothing changed. Files are written under ``DIR/_staging`` first and moved
into place with a rename, so a reader sees each partition whole, before or after; a
crash leaves the previous files readable and the next export finishes the work.
Directories starting with ``_`` are ignored by Spark, Hive and Trino. A table this
database has no rows of (or lacks) gets an empty file with its columns in the NULL
partition (``empty_key``), so every table has a file to read; the export of the release
before kept the internal tables at the root, which the next export moves
(``sweep_old_layout``).

Reading the lake (``open_lake``, ``lake_rows``): collector/publish/lake_read.py; what the
database gives it: lake_source.py; the
manifests and placing the files: lake_files.py.
"""

from __future__ import annotations

import datetime as dt
import fcntl
import json
import logging
import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import duckdb

from collector.publish.lake_days import DAY_COLUMNS, DAYS, DAYS_VERSION, days_select
from collector.publish.lake_dists import DIST_COLUMNS, DISTS, customer_key, digests, dists_select
from collector.publish.lake_files import (
    FORMAT,
    LAKE_TABLES,
    MANIFESTS,
    STAGING,
    LakeError,
    _held,
    _place,
    _q,
    _read_manifest,
    _remove_partition,
    _sweep,
    _sync_staged,
    _unlinked,
    _write_atomic,
    empty_key,
    sweep_old_layout,
    table_dir,
)
from collector.publish.lake_source import (
    columns_of,
    part_key,
    shard_of,
    source_select,
    tables_of,
    zoned,
)
from collector.publish.lake_views import empty_select, table_columns, write_guide
from collector.usage.zone_hours import zone_hours_sql
from shared.files import check_not_link, open_nofollow

__all__ = ["LAKE_TABLES", "LakeError", "ExportStats", "export_lake", "shard_of", "FORMAT"]

_SHARD = re.compile(r"[0-9a-f]{12}")
#: a column of a file with at most this many distinct values is dictionary-encoded
#: (kind, machine, operator, event strings, local day), the others plain at once: the
#: writer no longer builds a dictionary of the first thousands of times, loads or
#: sequence numbers to throw it away (a sixth of a first export's cycles COPY)
DICTIONARY = 256
log = logging.getLogger("collector.lake")


@dataclass
class ExportStats:
    """What one export did, per table: rows in the database, partitions, partitions
    written and removed."""
    shard: str
    tables: dict[str, dict[str, int]] = field(default_factory=dict)

    def rows(self, table: str) -> int:
        return self.tables.get(table, {}).get("rows", 0)

    def written(self) -> int:
        return sum(t["written"] for t in self.tables.values())

    def summary(self) -> str:
        return "; ".join(f"{name} {t['rows']} rows in {t['partitions']} partitions, "
                         f"{t['written']} written, {t['removed']} removed"
                         for name, t in self.tables.items())


def export_lake(con: duckdb.DuckDBPyConnection, out: str | Path,
                shard: str | None = None) -> ExportStats:
    """Bring this database's part of the lake at ``out`` up to date: the tables of
    LAKE_TABLES it has, only the partitions that changed. ``con`` may be a connection
    whose file access is confined to ``out`` (a serving collector's): everything it
    writes is under ``out``. Reads one snapshot of the database (a read-only
    transaction)."""
    out = Path(out).resolve()        # as Store.confine lists it
    shard = shard or shard_of(con)
    if not _SHARD.fullmatch(shard):
        raise LakeError(f"shard name {shard!r}: expected 12 hex digits")
    _unlinked(out / MANIFESTS).mkdir(parents=True, exist_ok=True)
    fd = open_nofollow(out / MANIFESTS / f".{shard}.lock", os.O_WRONLY | os.O_CREAT)
    with os.fdopen(fd, "w") as lock:
        # one export of a shard at a time (a serving collector may queue two)
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _export_locked(con, out, shard)


def _export_locked(con: duckdb.DuckDBPyConnection, out: Path, shard: str) -> ExportStats:
    mpath = out / MANIFESTS / f"{shard}.json"
    check_not_link(mpath)                   # replaced by each save: never a planted link
    manifest = _read_manifest(mpath)
    stage = _unlinked(out / STAGING) / f"{shard}-{os.getpid()}"
    for old in (out / STAGING).glob(f"{shard}-*"):     # a crashed export's of this shard
        shutil.rmtree(old, ignore_errors=True)
    stage.mkdir(parents=True, exist_ok=True)
    stats = ExportStats(shard)
    tables_out = dict(manifest.get("tables", {}))

    def save(entries: dict) -> None:
        _write_atomic(mpath, json.dumps(_manifest(shard, {**tables_out, **entries}), indent=1))

    con.execute("BEGIN TRANSACTION READ ONLY").fetchall()
    try:
        have = tables_of(con)
        for table in LAKE_TABLES:
            if table in have:
                entries = _export_table(con, table, have, out, stage, shard, tables_out,
                                        stats, save)
            else:               # a database of an older release: the table, empty
                want = table_columns(table)
                entries = {table: {"columns": [list(c) for c in want], "partitions": (
                    _empty_file(con, table, empty_select(want), {}, want,
                                tables_out.get(table, {}).get("partitions", {}), out,
                                stage, shard))}}
            tables_out.update(entries)
            save({})                        # progress is kept table by table
            for t, e in entries.items():
                try:
                    _sweep(out, t, shard, e)
                except OSError as err:      # a cleanup: it never fails the export
                    log.warning("lake: stray files of %s left in %s (%s)", t, out, err)
        save({})
        try:
            sweep_old_layout(out, shard)
        except OSError as err:
            log.warning("lake: stray files of the layout before left in %s (%s)", out, err)
        write_guide(out)
    finally:
        con.execute("ROLLBACK").fetchall()
        shutil.rmtree(stage, ignore_errors=True)
        try:
            (out / STAGING).rmdir()
        except OSError:
            pass
    return stats


def _manifest(shard: str, tables: dict) -> dict:
    return {"format": FORMAT, "shard": shard,
            "written_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "tables": tables}


def _empty_file(con, table: str, select: str, now: dict, columns: list[tuple[str, str]],
                held: dict, out: Path, stage: Path, shard: str) -> dict[str, dict]:
    """Where this collector has none of ``table``'s rows (``now`` empty), the table's
    empty file, with the columns a partition's file has (``select``: those, no rows), in the
    partition ``empty_key`` (NULL), so that every table of the lake has a file to read:
    its manifest entry, kept when the lake holds it with these ``columns``. Where it has
    rows, the empty file goes (none)."""
    key = empty_key(table)
    if now:
        if (table_dir(out, table) / key).is_dir():
            _remove_partition(table_dir(out, table) / key, shard)
        return {}
    h = "empty:" + ",".join(f"{c} {t}" for c, t in columns)
    if _held(held, out, table, key, 0, h):
        return {key: held[key]}
    staged = stage / table / key
    staged.mkdir(parents=True, exist_ok=True)
    con.execute(f"COPY ({select}) TO {_q(staged / 'part_0.parquet')} (FORMAT parquet)"
                ).fetchall()
    _sync_staged([staged])
    return {key: {"rows": 0, "hash": h,
                  "files": _place(staged, table_dir(out, table) / key, shard)}}


def _fingerprints(con, src: str, parts: list[str], hashed: str, days: str | None):
    """Per partition of ``src``: its values, (rows, fingerprint) and, with ``days`` (the
    cycles: a temporary table to hold their day summaries), the sum of the hashes of its
    rows with the zone their local days were computed in (what the summaries'
    fingerprints sum), all in one pass over the rows: the summaries are computed in it
    too, the partitions' fingerprints summed from theirs (sums of integers: the same
    whatever the grouping)."""
    by = ", ".join(parts)
    if days is None:
        sql = (f"SELECT {by}, count(*), CAST(sum(h) AS VARCHAR) FROM (SELECT {by}, "
               f"hash({hashed}) AS h FROM ({src}) s) GROUP BY {by}")
    else:
        con.execute(f"CREATE OR REPLACE TEMP TABLE {days} AS {days_select(src, hashed)}"
                    ).fetchall()
        sql = (f"SELECT {by}, sum(n), CAST(sum(h) AS VARCHAR), CAST(sum(zh) AS VARCHAR) "
               f"FROM {days} GROUP BY {by}")
    now, values, dnow = {}, {}, {}
    for r in con.execute(sql).fetchall():
        v, rest = list(r[:len(parts)]), r[len(parts):]
        k = part_key(parts, tuple(v))
        now[k], values[k] = (int(rest[0]), str(rest[1])), v
        if days is not None:
            dnow[k] = str(rest[2])
    return now, values, dnow


def _stage(con, select: str, target: Path, parts: list[str], keys: list[str],
           values: dict, every: bool = False, params: list | None = None) -> dict[str, int]:
    """Write the rows of ``select`` in the partitions ``keys`` under ``target``, one
    directory per partition: their rows. ``every``: the rows of ``select`` (with
    ``params``) are those of the keys, none to pick (a first export)."""
    lists = [[values[k][i] for k in keys] for i in range(len(parts))]
    types = {"customer_id": "VARCHAR[]", "day": "DATE[]"}
    pick = ", ".join(f"unnest(?::{types[p]}) AS {p}" for p in parts)
    on = " AND ".join(f"s.{p} = ch.{p}" for p in parts)
    sql = select.replace("{CHANGED}", "" if every else f"JOIN (SELECT {pick}) ch ON {on}")
    rows: dict[str, int] = {}
    for r in con.execute(f"COPY ({sql}) TO {_q(target)} (FORMAT parquet, PARTITION_BY "
                         f"({', '.join(parts)}), FILENAME_PATTERN 'part_{{i}}', "
                         f"DICTIONARY_SIZE_LIMIT {DICTIONARY}, RETURN_STATS)",
                         params if every else lists).fetchall():
        k = part_key(parts, tuple(r[5][p] for p in parts))
        rows[k] = rows.get(k, 0) + int(r[1])
    for k in keys:
        if not (target / k).is_dir():
            raise LakeError(f"partition {k} was not written where expected "
                            f"({target / k}); an id the path cannot hold?")
    return rows


def _stage_dists(con, table: str, now: dict, names: dict[str, str], before: dict, out: Path,
                 stage: Path) -> tuple[dict, dict, list[str], dict[str, int]]:
    """The customers' counts of the cycles (lake_dists.py), staged where their cycles
    changed: their fingerprints now and in the manifest, the customers to write and
    their rows."""
    if table != "cycles":
        return {}, {}, [], {}
    xnow = digests((k, h) for k, (_, h) in now.items())
    xold = before.get(DISTS, {}).get("partitions", {})
    xchanged = sorted(c for c, h in xnow.items() if not _held(xold, out, DISTS, c, None, h))
    if not xchanged:
        return xnow, xold, [], {}
    every = len(xchanged) == len(xnow)
    rows = _stage(con, dists_select(every), stage / DISTS, ["customer_id"], xchanged,
                  {c: [names[c]] for c in xchanged}, every=True,
                  params=[[names[c] for c in xchanged]])
    return xnow, xold, xchanged, rows


def _export_table(con, table: str, have: set[str], out: Path, stage: Path, shard: str,
                  before: dict, stats: ExportStats, save) -> dict[str, dict]:
    """Bring ``table``'s partitions up to date (for the cycles, their day summaries and
    counts too, each customer's right after its cycles'): the manifest entries."""
    # the cycles: temporary tables of the zones' offsets hour by hour, and of the day
    # summaries
    zones = f"_lake_zones_{os.getpid()}" if table == "cycles" and zoned(con, have) else None
    days = f"_lake_days_{os.getpid()}" if table == "cycles" else None
    cols = [c for c, _ in columns_of(con, table)]
    extra = ["local_day"] if table == "cycles" else []
    hashed = ", ".join(f'"{c}"' for c in cols + extra)
    try:
        if zones is not None:
            con.execute(zone_hours_sql(zones)).fetchall()
        src, parts = source_select(con, table, have, zones)
        return _export_partitions(con, table, src, parts, cols, extra, hashed, days, out,
                                  stage, shard, before, stats, save)
    finally:
        for t in (days, zones):
            if t is not None:
                con.execute(f"DROP TABLE IF EXISTS {t}").fetchall()


def _invalidate(before: dict, save, keys: set[str], replaced: dict[str, set[str]]) -> None:
    """Before the cycles partitions ``keys`` are replaced or removed, and the files of
    ``replaced[table]`` (the day summaries' and counts' keys): a manifest without the
    summaries and counts of the customers of ``keys`` and without those, so that a
    reader meanwhile, or after a crash, groups the cycles instead (lake_read checks),
    and the next export writes again what this one may have replaced (a summaries file
    of another zone is of the same cycles: were that zone set back, its entry would be
    held again)."""
    if not keys and not any(replaced.values()):
        return
    ours = {customer_key(k) for k in keys}
    entries = {}
    for t in (DAYS, DISTS):
        if isinstance(before.get(t), dict):
            entries[t] = {**before[t], "partitions": {
                k: v for k, v in before[t].get("partitions", {}).items()
                if customer_key(k) not in ours and k not in replaced[t]}}
    if entries:
        save(entries)


def _export_partitions(con, table: str, src: str, parts: list[str], cols: list[str],
                       extra: list[str], hashed: str, days: str | None, out: Path,
                       stage: Path, shard: str, before: dict,
                       stats: ExportStats, save) -> dict[str, dict]:
    now, values, zh = _fingerprints(con, src, parts, hashed, days)
    dnow = digests(zh.items(), DAYS_VERSION)            # per customer, as the counts
    # the table's empty file (this collector has none of its rows) is kept apart
    held = before.get(table, {}).get("partitions", {})
    old = {k: v for k, v in held.items() if k != empty_key(table)}
    dold = before.get(DAYS, {}).get("partitions", {}) if table == "cycles" else {}
    changed = sorted(k for k, (n, h) in now.items() if not _held(old, out, table, k, n, h))
    dchanged = sorted(k for k, h in dnow.items() if not _held(dold, out, DAYS, k, None, h))
    result = {k: v for k, v in old.items() if k in now}
    dresult = {k: v for k, v in dold.items() if k in dnow}
    keep = ", ".join([f's."{c}"' for c in cols] + [f"s.{c}" for c in extra]
                     + (["s.day"] if "day" in parts else []))
    rows = _stage(con, f"SELECT {keep} FROM ({src}) s {{CHANGED}}", stage / table, parts,
                  changed, values, len(changed) == len(now)) if changed else {}
    dcols = ", ".join(f"s.{c}" for c in ["customer_id"] + [c for c, _ in DAY_COLUMNS])
    names = {customer_key(k): v[0] for k, v in values.items()}     # customer: its id
    drows = _stage(con, f"SELECT {dcols} FROM {days} s {{CHANGED}}", stage / DAYS,
                   ["customer_id"], dchanged, {c: [n] for c, n in names.items()},
                   len(dchanged) == len(dnow)) if dchanged else {}
    xnow, xold, xchanged, xrows = _stage_dists(con, table, now, names, before, out, stage)
    xresult = {c: v for c, v in xold.items() if c in xnow}
    gone = sorted(set(old) - set(now))
    dgone = sorted(set(dold) - set(dnow))
    xgone = sorted(set(xold) - set(xnow))
    _sync_staged([stage / table, stage / DAYS, stage / DISTS] if table == "cycles"
                 else [stage / table])
    if table == "cycles":
        _invalidate(before, save, set(changed) | set(gone),
                    {DAYS: set(dchanged) | set(dgone), DISTS: set(xchanged) | set(xgone)})
    by_customer: dict[str, list[str]] = {}
    for k in changed:
        by_customer.setdefault(customer_key(k), []).append(k)
    for c in sorted(set(by_customer) | set(dchanged) | set(xchanged)):
        for k in by_customer.get(c, []):
            if k in rows:
                result[k] = {"rows": now[k][0], "hash": now[k][1],
                             "files": _place(stage / table / k, table_dir(out, table) / k,
                                             shard)}
        # after the customer's cycles: the summaries and counts of those
        if c in drows:
            dresult[c] = {"rows": drows[c], "hash": dnow[c],
                          "files": _place(stage / DAYS / c, table_dir(out, DAYS) / c,
                                          shard)}
        if c in xrows:
            xresult[c] = {"rows": xrows[c], "hash": xnow[c],
                          "files": _place(stage / DISTS / c, table_dir(out, DISTS) / c,
                                          shard)}
    for c in set(dresult):
        dresult[c]["cycles"] = xnow[c]      # the cycles they sum (lake_read checks)
    for t, ks in ((table, gone), (DAYS, dgone), (DISTS, xgone)):
        for k in ks:
            _remove_partition(table_dir(out, t) / k, shard)
    in_file = ", ".join([f's."{c}"' for c in cols if c != "customer_id"]
                        + [f"s.{c}" for c in extra])
    empty = f"SELECT {in_file} FROM ({src}) s LIMIT 0"
    result.update(_empty_file(con, table, empty, now, columns_of(con, table), held, out,
                              stage, shard))
    stats.tables[table] = {"rows": sum(n for n, _ in now.values()), "partitions": len(now),
                           "written": len(changed), "removed": len(gone)}
    entries = {table: {"columns": [[c, t] for c, t in columns_of(con, table)],
                       "partitions": dict(sorted(result.items()))}}
    if table == "cycles":
        stats.tables[DAYS] = {"rows": sum(p["rows"] for p in dresult.values()),
                              "partitions": len(dnow), "written": len(dchanged),
                              "removed": len(dgone)}
        entries[DAYS] = {"columns": [list(c) for c in DAY_COLUMNS],
                         "partitions": dict(sorted(dresult.items()))}
        stats.tables[DISTS] = {"rows": sum(p["rows"] for p in xresult.values()),
                               "partitions": len(xnow), "written": len(xchanged),
                               "removed": len(xgone)}
        entries[DISTS] = {"columns": [list(c) for c in DIST_COLUMNS],
                          "partitions": dict(sorted(xresult.items()))}
    return entries
