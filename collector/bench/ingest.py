"""``fleet-collector bench``: ingest throughput from many concurrent agents, over loopback.

Starts a real collector on a fresh DuckDB file, then N agent sessions (spread over a
few processes, one thread each) that send batches of synthetic summaries and wait
for each acknowledgement, as agents do. Reports acknowledged summaries per second and
checks the database afterwards: every summary must be there exactly once.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgspec
import zenoh

from shared import wire
from shared.zconfig import agent_config


def _sender(port: int, machines: list[str], per_machine: int, batch: int, t0: float) -> None:
    """Child process: one Zenoh session per machine, each sending its summaries."""
    enc = msgspec.msgpack.Encoder()
    errors = []
    lat: list[float] = []

    def one(machine: str) -> None:
        with zenoh.open(agent_config([f"tcp/127.0.0.1:{port}"])) as s:
            key = wire.keys.ingest("bench", machine)
            seq = 0
            while seq < per_machine:
                n = min(batch, per_machine - seq)
                cycles = [wire.CycleSummary(seq + i, "short_loading", t0 + 30 * (seq + i),
                                            t0 + 30 * (seq + i) + 28.5, "fllbfub", 4.2, 5.1,
                                            0.08) for i in range(n)]
                payload = enc.encode(wire.IngestBatch(1, "bench", machine, cycles))
                for _attempt in range(100):
                    ok = False
                    t_send = time.perf_counter()
                    for r in s.get(key, payload=payload, timeout=30):
                        if r.ok is not None and isinstance(
                                wire.decode(r.ok.payload.to_bytes()), wire.Ack):
                            ok = True
                    if ok:
                        lat.append(time.perf_counter() - t_send)
                        break
                    time.sleep(0.1)
                else:
                    errors.append(f"{machine}: batch at {seq} never acknowledged")
                    return
                seq += n

    threads = [threading.Thread(target=one, args=(m,)) for m in machines]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    print(json.dumps({"errors": errors, "latency": lat}))


def start_collector(db: Path, log_level: str) -> tuple[subprocess.Popen, int]:
    """A collector on a free loopback port and a fresh database, once it is up (at most
    20 s); the caller stops it."""
    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        port = so.getsockname()[1]
    col = subprocess.Popen([sys.executable, "-m", "collector.cli", "serve", "--db", str(db),
                            "--listen", f"tcp/127.0.0.1:{port}", "--log-level", log_level])
    side = Path(str(db) + ".collector.json")
    for _ in range(400):
        if side.exists() or col.poll() is not None:
            break
        time.sleep(0.05)
    return col, port


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--agents", type=int, default=50)
    ap.add_argument("--per-agent", type=int, default=4000, help="summaries per agent")
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--procs", type=int, default=5, help="sender processes")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--flood", action="store_true",
                    help="instead: one machine's ack latency, quiet and while another "
                         "floods the collector (collector/floodbench.py)")
    ap.add_argument("--profiles", type=int, default=0, metavar="N",
                   help="instead: time the profile and matching views over N synthetic "
                        "cycles (1000 machines, 50 customers)")
    ap.add_argument("--export", type=int, default=0, metavar="N",
                    help="instead: time the lake export of a database of N synthetic cycles "
                         "(first, again unchanged, after one more hour of cycles)")
    ap.add_argument("--lake", type=int, default=0, metavar="N",
                    help="instead: export N synthetic cycles (generated, no database file) "
                         "into a lake and time the profile views over it")
    ap.add_argument("--dir", metavar="DIR",
                    help="with --export/--lake: work in DIR (default: a temporary "
                         "directory; removed afterwards either way)")


PROFILE_QUERIES = ("machine_profile", "customer_profile", "operator_profile", "machine_week",
                   "recommendations", "r_histogram")


def _synthetic_cycles(n: int, first: int = 0) -> str:
    """SQL: cycles ``first`` to ``first + n - 1`` of the synthetic fleet (1000 machines of
    50 customers, one cycle every 40 s on each), in the columns of the cycles table."""
    return f"""
        SELECT 'C' || (m % 50) AS customer_id, 'M' || m AS machine_id, s AS seq, k AS kind,
               to_timestamp(1.7e9 + s * 40.0) AS started_at,
               to_timestamp(1.7e9 + s * 40.0 + 35) AS ended_at, 'flbfub' AS events,
               CASE WHEN k LIKE '%loading' THEN (i % 97) * 1.0 END::DOUBLE AS distance,
               CASE WHEN k LIKE '%loading' THEN 3 + (i % 300) / 100.0 END::DOUBLE AS load,
               0.08::DOUBLE AS fuel, 0::INTEGER AS edits, 'op' || (i % 7) AS operator,
               to_timestamp(1.7e9) AS received_at,
               CASE WHEN k LIKE '%loading' THEN 0.05 + (i % 11) / 100.0 END::DOUBLE AS load_sd
        FROM (SELECT i, i % 1000 AS m, i // 1000 AS s,
                     ['short_loading', 'short_loading', 'long_loading', 'cleaning',
                      'dormant'][1 + i % 5] AS k FROM range({int(first)}, {int(first + n)}) t(i))"""


def _fill(con, n: int, cycles: bool = True) -> None:
    """The synthetic fleet's registry, every machine's operating hours over its span (as
    schema-2 agents report them) and, with ``cycles``, its n cycles."""
    con.execute("""
        INSERT INTO machines (machine_id, customer_id, model, max_load, software,
                              first_seen, last_seen)
        SELECT 'M' || i, 'C' || (i % 50), 'L120', 6.0, 'bench', to_timestamp(1.7e9),
               to_timestamp(1.7e9) FROM range(1000) t(i)""").fetchall()
    if cycles:
        con.execute(f"INSERT INTO cycles {_synthetic_cycles(n)}").fetchall()
    h0, h1 = int(1.7e9 // 3600), int((1.7e9 + n / 1000 * 40.0) // 3600) + 1
    con.execute(f"""
        INSERT INTO operating SELECT 'C' || (m % 50), 'M' || m, 'bench',
               to_timestamp(h * 3600), 3600.0, 3400.0, 20.0, to_timestamp(1.7e9)
        FROM range(1000) t(m), range({h0}, {h1}) u(h)""").fetchall()


def _best(con, view: str, runs: int = 3) -> float:
    best = float("inf")
    for _ in range(runs):
        t0 = time.perf_counter()
        con.execute(f"SELECT * FROM {view}").fetchall()
        best = min(best, time.perf_counter() - t0)
    return round(best, 3)


def profile_bench(n: int) -> dict:
    """Fill a fresh database with n cycles (and their machines' operating hours) and
    time every profile view (best of 3)."""
    from collector.store import Store
    with tempfile.TemporaryDirectory() as tmp:
        st = Store(Path(tmp) / "profiles.duckdb")
        _fill(st.con, n)
        st.con.execute("CHECKPOINT").fetchall()
        res = {"cycles": n}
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


def export_bench(n: int, where: str | None = None) -> dict:
    """A database of n synthetic cycles exported into a fresh lake: the first export,
    the same again (nothing changed), and after one more hour of every machine's cycles;
    then machine_profile over the database and over the lake."""
    import shutil

    from collector.lake import export_lake, open_lake
    from collector.store import Store
    work = _workdir(where)
    try:
        st = Store(work / "fleet.duckdb")
        _fill(st.con, n)
        st.con.execute("CHECKPOINT").fetchall()
        res: dict = {"cycles": n}
        for step in ("first", "unchanged", "one_more_hour"):
            if step == "one_more_hour":             # 90 more cycles on each machine
                st.con.execute(f"INSERT INTO cycles {_synthetic_cycles(90_000, n)}").fetchall()
                st.con.execute("CHECKPOINT").fetchall()
            t0 = time.perf_counter()
            s = export_lake(st.con, work / "lake")
            res[f"export_{step}_s"] = round(time.perf_counter() - t0, 3)
            res[f"export_{step}_written"] = s.written()
        res["files"], res["bytes"] = _size(work / "lake")
        res["machine_profile_db_s"] = _best(st.con, "machine_profile")
        st.close()
        con = open_lake(work / "lake")
        res["machine_profile_lake_s"] = _best(con, "machine_profile")
        con.close()
        return res
    finally:
        shutil.rmtree(work, ignore_errors=True)


def lake_bench(n: int, where: str | None = None) -> dict:
    """n synthetic cycles, generated (no database file: a view over range()), exported
    into a fresh lake by the collector's own export; then every profile view over the
    lake, best of 3."""
    import shutil

    import duckdb

    from collector.lake import export_lake, open_lake
    from collector.store import table_ddl
    work = _workdir(where)
    try:
        con = duckdb.connect(":memory:")
        for name, ddl in table_ddl().items():
            if name != "cycles":
                con.execute(ddl).fetchall()
        _fill(con, n, cycles=False)
        con.execute(f"CREATE VIEW cycles AS {_synthetic_cycles(n)}").fetchall()
        t0 = time.perf_counter()
        export_lake(con, work / "lake", shard="00000000be4c")
        res: dict = {"cycles": n, "export_s": round(time.perf_counter() - t0, 1)}
        con.close()
        res["files"], res["bytes"] = _size(work / "lake")
        t0 = time.perf_counter()
        con = open_lake(work / "lake")
        res["open_s"] = round(time.perf_counter() - t0, 3)
        for view in PROFILE_QUERIES:
            res[view] = _best(con, view)
        con.close()
        return res
    finally:
        shutil.rmtree(work, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="fleet-collector bench", description=__doc__)
    add_arguments(ap)
    return run(ap.parse_args(argv))


def run(args: argparse.Namespace) -> int:
    if args.export or args.lake:
        res = export_bench(args.export, args.dir) if args.export else \
            lake_bench(args.lake, args.dir)
        if args.json:
            print(json.dumps(res, indent=2))
        elif args.export:
            print(f"lake export of a database of {res['cycles']:,} cycles (1000 machines, "
                  f"{res['files']:,} files, {res['bytes'] / 1e6:.0f} MB):")
            for step in ("first", "unchanged", "one_more_hour"):
                print(f"  {step.replace('_', ' '):<14} {res[f'export_{step}_s']:7.3f} s, "
                      f"{res[f'export_{step}_written']} partitions written")
            print(f"  machine_profile: {res['machine_profile_db_s']:.3f} s over the database, "
                  f"{res['machine_profile_lake_s']:.3f} s over the lake (best of 3)")
        else:
            print(f"lake of {res['cycles']:,} generated cycles (1000 machines, "
                  f"{res['files']:,} files, {res['bytes'] / 1e6:.0f} MB), exported in "
                  f"{res['export_s']} s, opened in {res['open_s']} s; best of 3:")
            for v in PROFILE_QUERIES:
                print(f"  SELECT * FROM {v:<18} {res[v]:.3f} s")
        return 0
    if args.flood:
        from collector.floodbench import flood_bench, print_flood
        res = flood_bench()
        print(json.dumps(res, indent=2)) if args.json else print_flood(res)
        return 0 if res["stored"] == res["expected"] else 1
    if args.profiles:
        res = profile_bench(args.profiles)
        if args.json:
            print(json.dumps(res, indent=2))
        else:
            print(f"profile views over {res['cycles']:,} cycles (1000 machines), best of 3:")
            for v in PROFILE_QUERIES:
                print(f"  SELECT * FROM {v:<18} {res[v]:.3f} s")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "bench.duckdb"
        col, port = start_collector(db, "WARNING")
        try:
            machines = [f"B{i:03d}" for i in range(args.agents)]
            groups = [machines[i::args.procs] for i in range(args.procs)]
            # cycles 30 s apart, all in the past (later than now + 1 day is implausible)
            t0 = time.time() - 30 * args.per_agent - 3600
            start = time.perf_counter()
            kids = [subprocess.Popen([sys.executable, "-m", "collector.bench", "--child",
                                      json.dumps([port, g, args.per_agent, args.batch, t0])],
                                     stdout=subprocess.PIPE, text=True) for g in groups if g]
            outs = [json.loads(k.communicate(timeout=1800)[0]) for k in kids]
            elapsed = time.perf_counter() - start
            errors = [e for o in outs for e in o["errors"]]
            lat = sorted(x for o in outs for x in o["latency"])
        finally:
            os.kill(col.pid, signal.SIGTERM)
            col.wait(120)
        import duckdb
        con = duckdb.connect(str(db), read_only=True)
        n, distinct = con.execute("SELECT count(*), count(DISTINCT (machine_id, seq)) "
                                  "FROM cycles").fetchone()
        con.close()
    total = args.agents * args.per_agent
    res = {"agents": args.agents, "summaries": total, "seconds": round(elapsed, 2),
           "per_second": round(total / elapsed), "rows_in_db": n, "distinct": distinct,
           "lost": total - n, "errors": errors[:5],
           "ack_latency_median_ms": round(1000 * lat[len(lat) // 2], 1) if lat else None,
           "ack_latency_p99_ms": round(1000 * lat[int(len(lat) * 0.99)], 1) if lat else None}
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"{args.agents} agents, {total:,} summaries in {elapsed:.2f} s: "
              f"{total / elapsed:,.0f} acknowledged summaries/s; database holds {n:,} "
              f"({distinct:,} distinct), lost {total - n}; batch of {args.batch} sent -> "
              f"committed and acknowledged: median {res['ack_latency_median_ms']} ms, "
              f"p99 {res['ack_latency_p99_ms']} ms")
    return 0 if n == total == distinct and not errors else 1


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--child":
        _sender(*json.loads(sys.argv[2]))
    else:
        sys.exit(main())
