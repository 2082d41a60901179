"""Benchmarks of the views and the lake: the profile views over N synthetic cycles, the
lake export of such a database, and the views over a lake (``fleet-collector bench
--profiles/--export/--lake``)."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import duckdb

from collector.publish.lake import export_lake
from collector.publish.lake_read import open_lake
from collector.store.db import Store
from collector.store.schema import table_ddl
from shared import duck

__all__ = ["PROFILE_QUERIES", "set_limits", "profile_bench", "export_bench", "lake_bench",
           "print_export", "print_lake", "print_profiles"]

PROFILE_QUERIES = ("machine_profile", "customer_profile", "operator_profile", "machine_week",
                   "recommendations", "r_histogram")


#: the synthetic machines' work, per machine: blocks of five cycles, each in its slot of
#: a 360 s block (s from the block's start): two short loading cycles, a long one, a
#: cleaning and a dormant cycle
_BLOCK_S = 360
_SLOTS = "[0, 60, 120, 240, 300]"


#: DuckDB settings of every connection a benchmark opens (``set_limits``)
_LIMITS: dict[str, str] = {}


def set_limits(memory: str | None = None, temp: str | None = None) -> None:
    """Every connection the benchmarks open afterwards gets this memory_limit and
    temp_directory (a machine shared with other jobs)."""
    _LIMITS.clear()
    _LIMITS.update({k: v for k, v in (("memory_limit", memory), ("temp_directory", temp))
                    if v})


def _limited(con: duckdb.DuckDBPyConnection) -> duckdb.DuckDBPyConnection:
    for k, v in _LIMITS.items():
        con.execute(f"SET {k} = '{v.replace(chr(39), '')}'").fetchall()
    return con


def _mix(i: str, a: int, p: int) -> str:
    """SQL: a deterministic pseudo-random integer in [0, p) of the BIGINT ``i`` (a
    multiplicative step modulo the prime p: consecutive i spread over the range)."""
    return f"(({i} * {a} + {a // 7}) % {p})"


def _synthetic_cycles(n: int, first: int = 0) -> str:
    """SQL: cycles ``first`` to ``first + n - 1`` of the synthetic fleet (1000 machines of
    50 customers), in the columns of the cycles table, at the precision the agent emits
    them (agent/identifier.py): loads to the kg, spread over 0-6 t (the machines'
    max_load; the mean of two uniform draws, most near 3 t), load_sd 0.050-0.150 t to
    the kg, durations to the ms (short loading 25-60 s, long 45-120 s, cleaning and
    dormant 20-60 s), distances to the mm (short loading 0-15 m, long 15-60 m), fuel
    to 5 decimals. Every machine works every kind, one block of five cycles per 360 s
    (``_BLOCK_S``), never overlapping. Deterministic: integer arithmetic on the
    cycle's number only."""
    u = "i"
    load_kg = f"({_mix(u, 2654435761, 6007)} % 6001 + {_mix(u, 2246822519, 6011)} % 6001) // 2"
    dur_ms = (f"CASE k WHEN 'short_loading' THEN 25000 + {_mix(u, 3266489917, 35023)} % 35001 "
              f"WHEN 'long_loading' THEN 45000 + {_mix(u, 668265263, 75011)} % 75001 "
              f"ELSE 20000 + {_mix(u, 374761393, 40009)} % 40001 END")
    dist_mm = (f"CASE k WHEN 'short_loading' THEN {_mix(u, 1103515245, 15013)} % 15001 "
               f"ELSE 15000 + {_mix(u, 1664525, 45007)} % 45001 END")
    return f"""
        SELECT 'C' || (m % 50) AS customer_id, 'M' || m AS machine_id, s AS seq, k AS kind,
               to_timestamp(1.7e9) + to_milliseconds(t_ms) AS started_at,
               to_timestamp(1.7e9) + to_milliseconds(t_ms + dur_ms) AS ended_at,
               'flbfub' AS events,
               CASE WHEN k LIKE '%loading' THEN ({dist_mm}) / 1000.0 END::DOUBLE AS distance,
               CASE WHEN k LIKE '%loading' THEN ({load_kg}) / 1000.0 END::DOUBLE AS load,
               round(dur_ms * (20 + i % 11) / 1e7, 5)::DOUBLE AS fuel, 0::INTEGER AS edits,
               'op' || (i % 7) AS operator, to_timestamp(1.7e9) AS received_at,
               CASE WHEN k LIKE '%loading' THEN (50 + {_mix(u, 2147483647, 1009)} % 101)
                    / 1000.0 END::DOUBLE AS load_sd
        FROM (SELECT *, {dur_ms} AS dur_ms
              FROM (SELECT i, i % 1000 AS m, i // 1000 AS s,
                           (i // 1000 // 5) * {_BLOCK_S * 1000}
                           + {_SLOTS}[1 + (i // 1000) % 5] * 1000 AS t_ms,
                           ['short_loading', 'short_loading', 'long_loading', 'cleaning',
                            'dormant'][1 + (i // 1000) % 5] AS k
                    FROM range({int(first)}, {int(first + n)}) t(i)))"""


def _span_s(n: int) -> float:
    """The seconds the synthetic fleet's first n cycles span on each machine."""
    return (n / 1000 / 5 + 1) * _BLOCK_S


def _fill(con: duckdb.DuckDBPyConnection, n: int, cycles: bool = True) -> None:
    """The synthetic fleet's registry, every machine's operating hours over its span (as
    schema-2 agents report them) and, with ``cycles``, its n cycles."""
    con.execute("""
        INSERT INTO machines (machine_id, customer_id, model, max_load, software,
                              first_seen, last_seen)
        SELECT 'M' || i, 'C' || (i % 50), 'L120', 6.0, 'bench', to_timestamp(1.7e9),
               to_timestamp(1.7e9) FROM range(1000) t(i)""").fetchall()
    if cycles:
        con.execute(f"INSERT INTO cycles {_synthetic_cycles(n)}").fetchall()
    h0, h1 = int(1.7e9 // 3600), int((1.7e9 + _span_s(n)) // 3600) + 1
    con.execute(f"""
        INSERT INTO operating SELECT 'C' || (m % 50), 'M' || m, 'bench',
               to_timestamp(h * 3600), 3600.0, 3400.0, 20.0, to_timestamp(1.7e9)
        FROM range(1000) t(m), range({h0}, {h1}) u(h)""").fetchall()


def _best(con: duckdb.DuckDBPyConnection, view: str, runs: int = 3) -> float:
    best = float("inf")
    for _ in range(runs):
        t0 = time.perf_counter()
        con.execute(f"SELECT * FROM {view}").fetchall()
        best = min(best, time.perf_counter() - t0)
    return round(best, 3)


def profile_bench(n: int) -> dict[str, Any]:
    """Fill a fresh database with n cycles (and their machines' operating hours) and
    time every profile view (best of 3)."""
    with tempfile.TemporaryDirectory() as tmp:
        st = Store(Path(tmp) / "profiles.duckdb")
        _limited(st.con)
        _fill(st.con, n)
        st.con.execute("CHECKPOINT").fetchall()
        res: dict[str, Any] = {"cycles": n}
        for view in PROFILE_QUERIES:
            res[view] = _best(st.con, view)
        st.close()
    return res


def _workdir(d: str | None) -> Path:
    if d is None:
        return Path(tempfile.mkdtemp(prefix="lakebench-"))
    p = Path(d) / f"lakebench-{os.getpid()}"
    p.mkdir(parents=True)
    return p


def _size(root: Path) -> tuple[int, int]:
    files = [p for p in root.rglob("*.parquet")]
    return len(files), sum(p.stat().st_size for p in files)


def export_bench(n: int, where: str | None = None) -> dict[str, Any]:
    """A database of n synthetic cycles exported into a fresh lake: the first export,
    the same again (nothing changed), and after one more hour of every machine's cycles;
    then machine_profile over the database and over the lake."""
    work = _workdir(where)
    try:
        st = Store(work / "fleet.duckdb")
        _limited(st.con)
        _fill(st.con, n)
        st.con.execute("CHECKPOINT").fetchall()
        res: dict[str, Any] = {"cycles": n}
        for step in ("first", "unchanged", "one_more_hour"):
            if step == "one_more_hour":             # 50 more cycles on each machine
                st.con.execute(f"INSERT INTO cycles {_synthetic_cycles(50_000, n)}").fetchall()
                st.con.execute("CHECKPOINT").fetchall()
            t0 = time.perf_counter()
            s = export_lake(st.con, work / "lake")
            res[f"export_{step}_s"] = round(time.perf_counter() - t0, 3)
            res[f"export_{step}_written"] = s.written()
        res["files"], res["bytes"] = _size(work / "lake")
        res["machine_profile_db_s"] = _best(st.con, "machine_profile")
        st.close()
        con = _limited(open_lake(work / "lake", confine=not _LIMITS))
        res["machine_profile_lake_s"] = _best(con, "machine_profile")
        con.close()
        return res
    finally:
        shutil.rmtree(work, ignore_errors=True)


def lake_bench(n: int, where: str | None = None, keep: bool = False) -> dict[str, Any]:
    """n synthetic cycles, generated (no database file: a view over range()), exported
    into a fresh lake by the collector's own export; then every profile view over the
    lake, best of 3. ``keep`` (with ``where``): the lake stays in DIR/lake-<n>, and a
    lake already there is timed as it is, not generated again."""
    if keep and where is None:
        raise ValueError("keeping the lake needs a directory for it (--dir)")
    work = Path(where) / f"lake-{n}" if keep and where else _workdir(where)
    lake = work if keep else work / "lake"
    try:
        res: dict[str, Any] = {"cycles": n, "export_s": None}
        if not (lake / "_manifests").is_dir():
            con = _limited(duck.connect(":memory:"))
            for name, ddl in table_ddl().items():
                if name != "cycles":
                    con.execute(ddl).fetchall()
            _fill(con, n, cycles=False)
            con.execute(f"CREATE VIEW cycles AS {_synthetic_cycles(n)}").fetchall()
            t0 = time.perf_counter()
            export_lake(con, lake, shard="00000000be4c")
            res["export_s"] = round(time.perf_counter() - t0, 1)
            con.close()
        res["files"], res["bytes"] = _size(lake)
        t0 = time.perf_counter()
        con = _limited(open_lake(lake, confine=not _LIMITS))
        res["open_s"] = round(time.perf_counter() - t0, 3)
        for view in PROFILE_QUERIES:
            res[view] = _best(con, view)
            res[f"{view}_load"] = os.getloadavg()[0]
        con.close()
        return res
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)


def print_export(res: dict[str, Any]) -> None:
    print(f"lake export of a database of {res['cycles']:,} cycles (1000 machines, "
          f"{res['files']:,} files, {res['bytes'] / 1e6:.0f} MB):")
    for step in ("first", "unchanged", "one_more_hour"):
        print(f"  {step.replace('_', ' '):<14} {res[f'export_{step}_s']:7.3f} s, "
              f"{res[f'export_{step}_written']} partitions written")
    print(f"  machine_profile: {res['machine_profile_db_s']:.3f} s over the database, "
          f"{res['machine_profile_lake_s']:.3f} s over the lake (best of 3)")


def print_lake(res: dict[str, Any]) -> None:
    made = "kept from before" if res["export_s"] is None else \
        f"exported in {res['export_s']} s"
    print(f"lake of {res['cycles']:,} generated cycles (1000 machines, "
          f"{res['files']:,} files, {res['bytes'] / 1e6:.0f} MB), {made}, opened in "
          f"{res['open_s']} s; best of 3 [load average after]:")
    for v in PROFILE_QUERIES:
        print(f"  SELECT * FROM {v:<18} {res[v]:.3f} s   [{res[f'{v}_load']:.1f}]")


def print_profiles(res: dict[str, Any]) -> None:
    print(f"profile views over {res['cycles']:,} cycles (1000 machines), best of 3:")
    for v in PROFILE_QUERIES:
        print(f"  SELECT * FROM {v:<18} {res[v]:.3f} s")
