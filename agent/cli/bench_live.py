"""``loader-agent bench``'s figures of the agent at work: live on stdin beside a real
collector on loopback, and the CAN decoder on a full bus."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from agent.simulate.generate import Scenario, simulate
from shared import duck, wire
from shared.signals import COLUMNS

__all__ = ["live_agent", "can_bench"]


def _proc_stats(pid: int) -> tuple[float, float]:
    """(resident MB, CPU seconds) of a process, from /proc."""
    rss = 0.0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss = int(line.split()[1]) / 1024
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return rss, (int(fields[11]) + int(fields[12])) / ticks


def live_agent(seconds: float) -> dict[str, Any]:
    """A real collector, and ``loader-agent run --stdin`` fed 50 Hz CSV lines in real
    time for ``seconds``: the agent's peak RSS, its growth and CPU share after start-up."""
    import signal
    import socket

    sim = simulate(Scenario("live", "experienced", "gravel", "short", duration=600,
                            rate_hz=50, seed=12))
    s = sim.samples()
    rest = [",".join(f"{getattr(s, c)[i]:.6g}" for c in COLUMNS[1:]) for i in range(len(s))]
    with tempfile.TemporaryDirectory() as tmp, socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        port = so.getsockname()[1]
        so.close()
        prof = Path(tmp) / "m.toml"
        prof.write_text(sim.machine.profile_toml())
        db = Path(tmp) / "live.duckdb"
        col = subprocess.Popen([sys.executable, "-m", "collector.cli", "serve", "--db", str(db),
                                "--listen", f"tcp/127.0.0.1:{port}", "--log-level", "WARNING"])
        import zenoh

        from shared.zconfig import client_config
        status_lag: list[float] = []
        decision: list[float] = []

        def on_status(sample: zenoh.Sample) -> None:
            m = wire.decode_as(sample.payload.to_bytes(), wire.Status)
            # m.t is the sample that decided the event: received - m.t is the agent's lag
            status_lag.append(time.time() - m.t)
            if m.last_event_t is not None:
                decision.append(m.t - m.last_event_t)

        time.sleep(1.0)
        zs = zenoh.open(client_config([f"tcp/127.0.0.1:{port}"]))
        zsub = zs.declare_subscriber(wire.keys.every_machine("bench", "status"), on_status)
        agent = subprocess.Popen(
            [sys.executable, "-m", "agent.cli.main", "run", "--stdin", "--machine", str(prof),
             "--customer", "bench", "--connect", f"tcp/127.0.0.1:{port}", "--spool",
             str(Path(tmp) / "spool"), "--drain", "5"], stdin=subprocess.PIPE, text=True)
        feed = agent.stdin
        assert feed is not None                      # stdin=PIPE
        try:
            feed.write(",".join(COLUMNS) + "\n")
            t_start = time.monotonic()
            # absolute sample times: a sample is stamped when it is written, as a sensor's is
            wall0 = time.time() - float(s.t[0])
            lines = [f"{wall0 + float(s.t[i]):.3f},{rest[i]}" for i in range(len(s))]
            warm = 5.0      # start-up (imports, session) is not the steady state
            cpu0: float | None = None
            mono0 = rss0 = 0.0
            peak = 0.0
            i = 0
            while time.monotonic() - t_start < seconds + warm and i < len(lines):
                now = time.time()
                while i < len(lines) and wall0 + float(s.t[i]) <= now:   # at its own time
                    feed.write(lines[i] + "\n")
                    i += 1
                feed.flush()
                rss, cpu = _proc_stats(agent.pid)
                peak = max(peak, rss)
                if cpu0 is None and time.monotonic() - t_start >= warm:
                    cpu0, mono0, rss0 = cpu, time.monotonic(), rss
                time.sleep(0.005)
            rss, cpu = _proc_stats(agent.pid)
            if cpu0 is None:
                raise RuntimeError(f"the live agent was measured for less than {warm:g} s")
            wall = time.monotonic() - mono0
            feed.close()
            agent.wait(60)
            os.kill(col.pid, signal.SIGTERM)
            col.wait(60)
            con = duck.connect(str(db), read_only=True)
            row = con.execute(
                "SELECT count(*), median(epoch(received_at) - epoch(ended_at)) "
                "FROM cycles").fetchone()
            assert row is not None                   # an aggregate has one row
            n, lat = row
            con.close()
        finally:
            zsub.undeclare()
            zs.close()
            for p in (agent, col):
                if p.poll() is None:
                    p.kill()
    lag = sorted(status_lag)
    dec = sorted(decision)
    return {"live_rss_mb": round(max(peak, rss), 1),
            "live_rss_growth_mb_per_min": round((rss - rss0) / wall * 60, 2),
            "live_cpu_pct": 100 * (cpu - cpu0) / wall, "live_cycles": n,
            "live_latency_s": None if lat is None else round(float(lat), 2),
            "status_lag_ms": round(1000 * lag[len(lag) // 2], 1) if lag else None,
            "status_lag_p95_ms": round(1000 * lag[int(len(lag) * 0.95)], 1) if lag else None,
            "status_n": len(lag),
            "decision_delay_s": round(dec[len(dec) // 2], 2) if dec else None,
            "decision_delay_max_s": round(dec[-1], 2) if dec else None}


def can_bench() -> dict[str, Any]:
    """Decode and resample a 500 kbit/s bus at full load: our J1939 messages at their
    rates plus other ECUs' traffic filling the bus (8-byte extended frames)."""
    from agent.source.can import CanMapping, Resampler, encode_frames
    deploy = Path(__file__).resolve().parents[2] / "deploy"
    m = CanMapping.load(deploy / "loader.dbc", deploy / "can-mapping.toml")
    sim = simulate(Scenario("can", "experienced", "gravel", "short", duration=60, rate_hz=50,
                            seed=1))
    ours = encode_frames(sim.samples(), m,
                         {"ETC1": 50.0, "LOADER_HYD": 50.0, "ETC2": 10.0, "LFE": 20.0})
    span = ours[-1][0] - ours[0][0]
    other = int(500_000 / 130 * span) - len(ours)
    ts = np.sort(np.random.default_rng(0).uniform(ours[0][0], ours[-1][0], other))
    frames = sorted(ours + [(float(t), 0x18F00400 + i % 50, b"\0" * 8)
                            for i, t in enumerate(ts.tolist())])
    r = Resampler(m)
    t0 = time.perf_counter()
    for t, fid, d in frames:
        r.feed(t, fid, d)
        if r.stats["frames"] % 400 == 0:
            r.samples_until(t)
    r.samples_until(frames[-1][0])
    el = time.perf_counter() - t0
    return {"can_frames_per_s": round(len(frames) / span), "can_cpu_pct": 100 * el / span}
