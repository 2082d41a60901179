"""``fleet-collector bench --flood``: one honest machine's acknowledgement latency, quiet
and while another machine floods the collector (the red team's attack with one stolen
certificate: poison batches, junk payloads and liveliness churn, as fast as it can).

A real collector on a fresh DuckDB file on loopback; the honest machine sends a batch
every 0.2 s and waits for its acknowledgement, as a live agent does; the flooder runs in
a process of its own (niced: on this benchmark's machine it shares the collector's
cores, which a remote attacker does not), sends FLOOD_RATE messages a second without
waiting for replies (20 times the red team's 50 poison batches a second) and churns a
liveliness token. The figure that matters is the honest machine's p99 under the flood
against its quiet p99, measured in the same run.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

from collector.bench.ingest import start_collector
from shared import duck, wire
from shared.zconfig import agent_config, client_config

#: messages a second the flooder sends, and liveliness changes a second
FLOOD_RATE = 1000
CHURN_RATE = 200
#: seconds between the honest machine's batches
PACE = 0.2


def _honest(port: int, batches: int, size: int, seq0: int, t0: float) -> list[float]:
    """Latencies (s) of ``batches`` acknowledged batches of ``size`` summaries."""
    lat = []
    nxt = time.monotonic()
    with zenoh.open(agent_config([f"tcp/127.0.0.1:{port}"])) as s:
        key = wire.keys.ingest("honest", "H1")
        for b in range(batches):
            seq = seq0 + b * size
            cycles = [wire.CycleSummary(seq + i, "short_loading", t0 + 30 * (seq + i),
                                        t0 + 30 * (seq + i) + 28.5, "fllbfub", 4.2, 5.1,
                                        0.08) for i in range(size)]
            payload = wire.encode(wire.IngestBatch(1, "honest", "H1", cycles))
            nxt += PACE
            time.sleep(max(0.0, nxt - time.monotonic()))
            t = time.perf_counter()
            for _attempt in range(50):
                if any(r.ok is not None and isinstance(wire.decode(r.ok.payload.to_bytes()),
                                                       wire.Ack)
                       for r in s.get(key, payload=payload, timeout=30)):
                    break
            lat.append(time.perf_counter() - t)
    return lat


def _flooder(port: int, seconds: float) -> None:
    """Child process: poison, junk and liveliness churn on fleet/evil/X1, not waiting."""
    now = time.time()
    good = wire.CycleSummary(0, "short_loading", now - 600, now - 590, "flbfub", 2.0, 5.0,
                             0.1)
    import msgspec
    poisons = [
        wire.encode(wire.IngestBatch(1, "evil", "X1", [msgspec.structs.replace(
            good, seq=2**63)])),
        wire.encode(wire.IngestBatch(1, "evil", "X1", [msgspec.structs.replace(
            good, edits=2**40)] * 200)),
        os.urandom(65536),
        b"\x91" * 100_000,
    ]
    end = time.monotonic() + seconds
    sent = [0]

    def spam() -> None:
        with zenoh.open(client_config([f"tcp/127.0.0.1:{port}"])) as s:
            k = 0
            pending = []
            t0 = time.monotonic()
            while time.monotonic() < end:
                pending.append(s.get(wire.keys.ingest("evil", "X1"), payload=poisons[k % 4],
                                     timeout=2))
                k += 1
                if len(pending) > 200:     # bound what this process holds
                    pending = pending[100:]
                time.sleep(max(0.0, t0 + k / FLOOD_RATE - time.monotonic()))
            sent[0] += k

    def churn() -> None:
        with zenoh.open(client_config([f"tcp/127.0.0.1:{port}"])) as s:
            k = 0
            t0 = time.monotonic()
            while time.monotonic() < end:
                s.liveliness().declare_token(wire.keys.alive("evil", "X1")).undeclare()
                k += 1
                time.sleep(max(0.0, t0 + k / CHURN_RATE - time.monotonic()))

    threads = [threading.Thread(target=spam), threading.Thread(target=churn)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    print(json.dumps({"sent": sent[0]}))


def _p(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(len(xs) * q))]


def flood_bench(batches: int = 150, size: int = 100, procs: int = 1) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "bench.duckdb"
        col, port = start_collector(db, "ERROR")
        try:
            t0 = time.time() - 30 * 2 * batches * size - 3600
            quiet = _honest(port, batches, size, 0, t0)
            floods = [subprocess.Popen(["nice", "-n", "10", sys.executable, "-m",
                                        "collector.bench.flood", "--child", str(port),
                                        "3600"],
                                       stdout=subprocess.PIPE, text=True)
                      for _ in range(procs)]
            time.sleep(1.0)                   # the flood under way
            t = time.monotonic()
            flooded = _honest(port, batches, size, batches * size, t0)
            took = time.monotonic() - t
            for f in floods:
                os.kill(f.pid, signal.SIGTERM)
            for f in floods:
                f.wait(30)
        finally:
            os.kill(col.pid, signal.SIGTERM)
            col.wait(120)
        con = duck.connect(str(db), read_only=True)
        stored = con.execute("SELECT count(*) FROM cycles WHERE machine_id = 'H1'"
                             ).fetchall()[0][0]
        put_off = con.execute("SELECT coalesce(sum(count), 0) FROM rejected_counts"
                              ).fetchall()[0][0]
        con.close()
    return {"batches": batches, "size": size, "stored": stored,
            "expected": 2 * batches * size, "flood_seconds": round(took, 1),
            "flood_messages_refused_or_put_off": int(put_off),
            "quiet_median_ms": round(1000 * _p(quiet, 0.5), 1),
            "quiet_p99_ms": round(1000 * _p(quiet, 0.99), 1),
            "flood_median_ms": round(1000 * _p(flooded, 0.5), 1),
            "flood_p99_ms": round(1000 * _p(flooded, 0.99), 1),
            "p99_ratio": round(_p(flooded, 0.99) / _p(quiet, 0.99), 2)}


def print_flood(res: dict) -> None:
    print(f"honest machine, {res['batches']} batches of {res['size']} every {PACE:g} s, "
          f"ack latency: "
          f"quiet median {res['quiet_median_ms']} ms, p99 {res['quiet_p99_ms']} ms; under "
          f"a flood from another machine ({FLOOD_RATE} messages/s and {CHURN_RATE} "
          f"liveliness changes/s; {res['flood_messages_refused_or_put_off']:,} refused or "
          f"put off in {res['flood_seconds']} s) median "
          f"{res['flood_median_ms']} ms, p99 {res['flood_p99_ms']} ms: p99 x"
          f"{res['p99_ratio']}; stored {res['stored']} of {res['expected']}")


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--child":
        signal.signal(signal.SIGTERM, lambda *a: os._exit(0))
        _flooder(int(sys.argv[2]), float(sys.argv[3]))
