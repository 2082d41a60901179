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

from collector.ingest.sidecar import sidecar_path
from shared import duck, wire
from shared.zconfig import agent_config

__all__ = ["start_collector", "ingest_bench"]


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
    side = sidecar_path(db)
    for _ in range(400):
        if side.exists() or col.poll() is not None:
            break
        time.sleep(0.05)
    return col, port



def ingest_bench(args: argparse.Namespace) -> int:
    """Agents (--agents, spread over --procs processes) sending --per-agent summaries in
    batches of --batch to a fresh collector; 1 if one was lost or doubled."""
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "bench.duckdb"
        col, port = start_collector(db, "WARNING")
        try:
            machines = [f"B{i:03d}" for i in range(args.agents)]
            groups = [machines[i::args.procs] for i in range(args.procs)]
            # cycles 30 s apart, all in the past (later than now + 1 day is implausible)
            t0 = time.time() - 30 * args.per_agent - 3600
            start = time.perf_counter()
            kids = [subprocess.Popen([sys.executable, "-m", "collector.bench.ingest", "--child",
                                      json.dumps([port, g, args.per_agent, args.batch, t0])],
                                     stdout=subprocess.PIPE, text=True) for g in groups if g]
            outs = [json.loads(k.communicate(timeout=1800)[0]) for k in kids]
            elapsed = time.perf_counter() - start
            errors = [e for o in outs for e in o["errors"]]
            lat = sorted(x for o in outs for x in o["latency"])
        finally:
            os.kill(col.pid, signal.SIGTERM)
            col.wait(120)
        con = duck.connect(str(db), read_only=True)
        n, distinct = con.execute("SELECT count(*), count(DISTINCT (machine_id, seq)) "
                                  "FROM cycles").fetchall()[0]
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



if __name__ == "__main__":        # a sender process of ingest_bench
    _sender(*json.loads(sys.argv[2]))
