"""The lake's files (collector/publish/lake.py writes them, lake_read.py reads them):
the manifests, and each partition's files placed with a rename, removed, and checked
against the manifest.

A collector writes and removes only its own files (``<shard>.parquet``, or
``<shard>-<n>.parquet`` where one partition took several), and replaces a file of the
release before the lake (``data_0.parquet``) in one rename.
"""

from __future__ import annotations

import json
import os
import re
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from collector.publish.lake_days import DAYS
from collector.publish.lake_dists import DISTS
from shared.files import replace_file

__all__ = ["LAKE_TABLES", "FORMAT", "MANIFESTS", "STAGING", "INTERNAL", "LakeError",
           "pattern", "table_files", "table_dir", "empty_key"]

#: the tables the views read, in the order they are written (the registry first, so a
#: reader never meets a cycle of a machine it does not know), with the column whose UTC
#: day partitions them (None: by customer only)
LAKE_TABLES: dict[str, str | None] = {"machines": None, "operating": "hour",
                                      "cycles": "started_at", "tickets": "weighed_at"}

#: manifest format; a reader refuses a newer one
FORMAT = 1
MANIFESTS = "_manifests"
STAGING = "_staging"
#: the folder of the tables only the lake's own reader uses (the day summaries and the
#: counts): Spark, Hive and Trino skip a folder starting with ``_``; DuckDB's ``**`` does not
INTERNAL = "_internal"
#: the partition value Hive, Spark, Trino, Arrow and DuckDB read as NULL: the folder of
#: a table's empty file (its columns, no rows) where a collector has none of its rows
NULL_PARTITION = "__HIVE_DEFAULT_PARTITION__"
#: files of the release before the lake (one data_0.parquet per partition): replaced
_LEGACY = re.compile(r"data_\d+\.parquet")


class LakeError(ValueError):
    """A lake that cannot be read or written as asked: its message is for the user."""


def table_dir(lake: Path, table: str) -> Path:
    """``table``'s folder in the lake: the internal ones under INTERNAL."""
    return lake / INTERNAL / table if table in (DAYS, DISTS) else lake / table


def empty_key(table: str) -> str:
    """The partition of ``table``'s empty file (customer_id, and day where it is
    partitioned by day, NULL)."""
    return "/".join(f"{p}={NULL_PARTITION}" for p in
                    ["customer_id", "day"][:pattern(table).count("/")])


def pattern(table: str) -> str:
    """The glob of ``table``'s files under its directory: by customer (the registry, the
    day summaries, the counts), or by customer and day (the others)."""
    by_customer = table in (DAYS, DISTS) or (table in LAKE_TABLES and LAKE_TABLES[table] is None)
    return "*/*.parquet" if by_customer else "*/*/*.parquet"


def table_files(lake: Path, table: str) -> set[str]:
    """``table``'s Parquet files in the lake, as the glob of ``pattern`` reads them, as
    paths relative to its directory (``customer_id=<c>[/day=<d>]/<file>``); a directory
    that is gone or cannot be read meanwhile holds none."""
    return _files_under(table_dir(lake, table), pattern(table).count("/"))


def _files_under(root: Path, depth: int) -> set[str]:
    """The Parquet files ``depth`` directories below ``root``, relative to it."""
    dirs = [("", str(root))]
    for _ in range(depth):
        dirs = [(rel + e.name + "/", e.path) for rel, d in dirs for e in _scan(d)
                if e.is_dir()]
    return {rel + e.name for rel, d in dirs for e in _scan(d)
            if e.name.endswith(".parquet") and e.is_file()}


def _scan(d: str) -> list[os.DirEntry]:
    try:
        return list(os.scandir(d))
    except OSError:
        return []


def _q(s: str | Path) -> str:
    return "'" + str(s).replace("'", "''") + "'"


def _read_manifest(path: Path) -> dict:
    try:
        m = json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as e:
        raise LakeError(f"{path}: not a lake manifest ({e})") from None
    if not isinstance(m, dict) or not isinstance(m.get("tables", {}), dict):
        raise LakeError(f"{path}: not a lake manifest")
    if m.get("format", 0) > FORMAT:
        raise LakeError(f"{path}: lake format {m.get('format')}, newer than this release "
                        f"reads ({FORMAT})")
    return m


def _write_atomic(path: Path, text: str) -> None:
    """Replace ``path`` whole, never through a link planted at it (shared/files.py)."""
    _unlinked(path.parent)
    replace_file(path, text.encode())


def _unlinked(path: Path) -> Path:
    """``path`` (absolute, below the lake's resolved root), if no directory on the way
    is a symbolic link: someone who can write in the lake must not make an export
    write elsewhere through one."""
    if path.resolve() != path:
        raise LakeError(f"{path}: leads through a symbolic link (to {path.resolve()}); "
                        "refusing to write through it")
    return path


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _sync_staged(dirs: list[Path]) -> None:
    """Flush every staged file under ``dirs`` to disk at once (a few threads: the disk
    takes them together, a quarter of the time of one after the other), so that placing
    them renames files already there (``_place``)."""
    files = [p for d in dirs if d.is_dir() for p in d.rglob("*.parquet")]
    if files:
        with ThreadPoolExecutor(max_workers=8) as pool:
            list(pool.map(_fsync, files))


def _ours(shard: str, name: str) -> bool:
    """A file this shard wrote: <shard>.parquet or <shard>-<n>.parquet."""
    return name == f"{shard}.parquet" or (name.startswith(f"{shard}-")
                                          and name.endswith(".parquet"))


def _place(staged: Path, final: Path, shard: str) -> list[str]:
    """Move the staged files of one partition, flushed to disk (``_sync_staged``), into
    its directory, each with a rename (a reader sees the partition before or after,
    never half of it); remove this shard's other files there and the previous release's.
    A partition the lake has no directory of yet gets the staged directory, renamed
    whole. The new files' names."""
    _unlinked(final)
    new = sorted(staged.glob("*.parquet"))
    names = [f"{shard}.parquet" if i == 0 else f"{shard}-{i}.parquet"
             for i in range(len(new))]
    if not final.exists():
        if _place_new(staged, new, names, final):
            return names
        new = [staged / n for n in names]       # named as placed, still staged
    final.mkdir(parents=True, exist_ok=True)
    legacy = sorted(p for p in final.iterdir() if _LEGACY.fullmatch(p.name))
    for i, (src, name) in enumerate(zip(new, names, strict=True)):
        if i == 0 and legacy and not (final / name).exists():
            # an export of the release before: its file is replaced by ours in one
            # rename, then renamed, so at no instant are both visible
            os.replace(src, legacy[0])
            os.replace(legacy[0], final / name)
            legacy = legacy[1:]
        else:
            try:
                os.replace(src, final / name)
            except FileNotFoundError:     # another collector removed the emptied directory
                final.mkdir(parents=True, exist_ok=True)
                os.replace(src, final / name)
    for p in final.iterdir():
        if (_ours(shard, p.name) and p.name not in names) or _LEGACY.fullmatch(p.name):
            p.unlink()
    return names


def _place_new(staged: Path, new: list[Path], names: list[str], final: Path) -> bool:
    """Name the staged files as placed and rename their directory to ``final``, which
    the lake has none of; False (the files renamed, still staged) when another collector
    made it meanwhile and put a file in it (renaming onto an empty directory replaces
    it, and a file it moves there afterwards lands in ours)."""
    for src, name in zip(new, names, strict=True):
        os.replace(src, staged / name)
    final.parent.mkdir(parents=True, exist_ok=True)
    # DuckDB made it 0755 whatever the umask: the mode of the directory it goes into,
    # as a directory made there would have (a lake shared by a group stays so)
    os.chmod(staged, final.parent.stat().st_mode & 0o2777)
    try:
        os.rename(staged, final)
    except OSError:
        return False
    return True


def _remove_partition(final: Path, shard: str) -> None:
    if not final.is_dir():
        return
    _unlinked(final)                         # never remove files where a link leads
    for p in final.iterdir():
        if _ours(shard, p.name) or _LEGACY.fullmatch(p.name):
            p.unlink()
    for d in (final, final.parent):         # empty directories go too
        try:
            d.rmdir()
        except OSError:
            break


def _held(before: dict, out: Path, table: str, k: str, n: int | None, h: str) -> bool:
    """The lake holds partition k as the database has it (its files still there; rows
    not compared where ``n`` is None)."""
    b = before.get(k)
    if not isinstance(b, dict) or (n is not None and b.get("rows") != n) or \
            b.get("hash") != h:
        return False
    names = b.get("files")
    return isinstance(names, list) and bool(names) and all(
        isinstance(f, str) and (table_dir(out, table) / k / f).is_file() for f in names)


def _sweep(out: Path, table: str, shard: str, entry: dict) -> int:
    """Remove this shard's files of ``table`` that its manifest ``entry`` does not list
    (a crashed export's, placed before its manifest was written and no longer wanted).
    The files removed. Files and directories that vanish meanwhile (another collector's
    cleanup) are passed over."""
    listed = {f"{k}/{f}" for k, p in entry.get("partitions", {}).items()
              for f in p.get("files", [])}
    return _unlink_ours(table_dir(out, table), table_files(out, table) - listed, shard)


def _unlink_ours(root: Path, rels: set[str], shard: str) -> int:
    """Remove the files ``rels`` (``part/name`` under ``root``) that are this shard's,
    never through a planted link; a partition directory emptied goes too. The files
    removed; files and directories that vanish meanwhile (another collector's cleanup)
    are passed over."""
    gone = 0
    for rel in sorted(rels):
        part, name = rel.rsplit("/", 1)
        if not _ours(shard, name) or (root / part).resolve() != root / part:
            continue                        # not ours, or through a planted link
        try:
            (root / rel).unlink()
            gone += 1
        except FileNotFoundError:
            continue
        if not _scan(str(root / part)):
            _remove_partition(root / part, shard)     # an emptied directory goes too
    return gone


def sweep_old_layout(out: Path, shard: str) -> int:
    """Remove this shard's files of the internal tables where the releases before kept
    them, at the lake's root (``cycle_days/customer_id=<c>/`` and ``cycle_dists/...``,
    and the day summaries' file per cycles partition, ``cycle_days/customer_id=<c>/
    day=<d>/``), which this release's reader no longer reads: once their replacements
    under INTERNAL are placed. The files removed."""
    gone = 0
    for table in (DAYS, DISTS):
        root = out / table
        gone += _unlink_ours(root, _files_under(root, 1) | _files_under(root, 2), shard)
        try:
            root.rmdir()
        except OSError:
            pass
    return gone
