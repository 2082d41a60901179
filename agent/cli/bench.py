"""``loader-agent bench``: speed and memory of the identifier, as reported in the README."""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from agent.cli.common import Progress
from agent.cycles import matcher
from agent.estimates import load
from agent.events import fast
from agent.events.frontend import make_frontend
from agent.identifier import BLOCK, Identifier
from agent.simulate.generate import COLUMN_ORDER, Scenario, simulate
from shared.signals import Samples

HELP = "measure identification speed and streaming memory (figures for the README)"
DESCRIPTION = """\
Measures, on one simulated hour of mixed work at 50 Hz (repeated for 10 hours):
  - identification of an already-loaded 10-hour log (samples/s), and event
    detection alone, compiled and numpy reference;
  - streaming in 1-second chunks (samples/s);
  - `loader-agent identify` on the 10-hour CSV (1.8 million rows), wall time with
    parsing, in a child process, and DuckDB's bare read of the same file into numpy
    (also in a child process) for comparison;
  - resident memory and identifier state after 1 and after 10 hours of streaming
    in 1-second chunks, in a child process (neither may grow with the stream).
Machines are shared and noisy: each figure is the best of --repeat runs.
"""

COLS = ("t", "shaft_speed", "direction", "gear", "lift_angle", "tilt_angle", "ls_pressure",
        "fuel_rate")


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help=HELP, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workdir", help="where to keep the 10-hour CSV (default: a temp dir)")
    p.add_argument("--repeat", type=int, default=3, help="runs per figure (best is kept)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--live", type=float, default=90.0, metavar="SECONDS",
                   help="how long to measure the live agent at 50 Hz (0: skip)")
    p.set_defaults(run=run)


def _hour(seed: int = 1):
    sim = simulate(Scenario("bench", "experienced", "gravel", "mixed", duration=3600,
                            rate_hz=50, seed=seed))
    c = sim.columns
    s = Samples(**{f: c[f].astype(float) for f in COLS}, operator=c["operator"])
    return sim, s


def _repeat(s: Samples, hours: int) -> Samples:
    span = float(s.t[-1] - s.t[0]) + 0.02
    parts = []
    for k in range(hours):
        p = Samples(**{f: getattr(s, f) for f in s.__slots__})
        p.t = s.t + k * span
        parts.append(p)
    return Samples.concat(parts)


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _rss_mb() -> float:
    """Current resident set size (MB), from /proc where available."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _stream_child(hours: int) -> None:
    """Child-process body: stream ``hours`` of data in 1-s chunks; print the resident
    memory and the identifier's state size after the first hour and at the end."""
    import gc
    import pickle

    sim, s = _hour()
    prof = _profile(sim)
    del sim
    gc.collect()
    ident = Identifier(prof)
    span = float(s.t[-1] - s.t[0]) + 0.02
    n = cycles = 0
    marks = {}
    for k in range(hours):
        base = s.t + k * span
        for i in range(0, len(s), 50):
            part = s.slice(i, i + 50)
            part.t = base[i:i + 50]
            cycles += len(ident.update(part))
            n += len(part)
        if k in (0, hours - 1):
            gc.collect()
            marks[k + 1] = {"rss_mb": round(_rss_mb(), 1),
                            "state_kb": round(len(pickle.dumps(ident)) / 1024, 1)}
    cycles += len(ident.flush())
    print(json.dumps({"samples": n, "cycles": cycles, "marks": marks}))


def _proc_stats(pid: int) -> tuple[float, float]:
    """(resident MB, CPU seconds) of a process, from /proc."""
    rss = 0.0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss = int(line.split()[1]) / 1024
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return rss, (int(fields[11]) + int(fields[12])) / ticks


def live_agent(seconds: float) -> dict:
    """A real collector, and ``loader-agent run --stdin`` fed 50 Hz CSV lines in real
    time for ``seconds``: the agent's peak RSS, its growth and CPU share after start-up."""
    import signal
    import socket

    sim = simulate(Scenario("live", "experienced", "gravel", "short", duration=600,
                            rate_hz=50, seed=12))
    s = Samples(**{f: sim.columns[f].astype(float) for f in COLS})
    rest = [",".join(f"{getattr(s, c)[i]:.6g}" for c in COLS[1:]) for i in range(len(s))]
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

        from shared import wire
        from shared.zconfig import client_config
        status_lag: list[float] = []
        decision: list[float] = []

        def on_status(sample) -> None:
            m = wire.decode(sample.payload.to_bytes())
            # m.t is the sample that decided the event: received - m.t is the agent's lag
            status_lag.append(time.time() - m.t)
            if m.last_event_t is not None:
                decision.append(m.t - m.last_event_t)

        time.sleep(1.0)
        zs = zenoh.open(client_config([f"tcp/127.0.0.1:{port}"]))
        zsub = zs.declare_subscriber("fleet/bench/*/status", on_status)
        agent = subprocess.Popen(
            [sys.executable, "-m", "agent.cli.main", "run", "--stdin", "--machine", str(prof),
             "--customer", "bench", "--connect", f"tcp/127.0.0.1:{port}", "--spool",
             str(Path(tmp) / "spool"), "--drain", "5"], stdin=subprocess.PIPE, text=True)
        try:
            agent.stdin.write(",".join(COLS) + "\n")
            t_start = time.monotonic()
            # absolute sample times: a sample is stamped when it is written, as a sensor's is
            wall0 = time.time() - float(s.t[0])
            lines = [f"{wall0 + float(s.t[i]):.3f},{rest[i]}" for i in range(len(s))]
            warm = 5.0      # start-up (imports, session) is not the steady state
            cpu0 = None
            peak = 0.0
            i = 0
            while time.monotonic() - t_start < seconds + warm and i < len(lines):
                now = time.time()
                while i < len(lines) and wall0 + float(s.t[i]) <= now:   # at its own time
                    agent.stdin.write(lines[i] + "\n")
                    i += 1
                agent.stdin.flush()
                rss, cpu = _proc_stats(agent.pid)
                peak = max(peak, rss)
                if cpu0 is None and time.monotonic() - t_start >= warm:
                    cpu0, mono0, rss0 = cpu, time.monotonic(), rss
                time.sleep(0.005)
            rss, cpu = _proc_stats(agent.pid)
            wall = time.monotonic() - mono0
            agent.stdin.close()
            agent.wait(60)
            import duckdb
            os.kill(col.pid, signal.SIGTERM)
            col.wait(60)
            con = duckdb.connect(str(db), read_only=True)
            n, lat = con.execute(
                "SELECT count(*), median(epoch(received_at) - epoch(ended_at)) "
                "FROM cycles").fetchone()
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


def can_bench() -> dict:
    """Decode and resample a 500 kbit/s bus at full load: our J1939 messages at their
    rates plus other ECUs' traffic filling the bus (8-byte extended frames)."""
    import numpy as np

    from agent.source.can import CanMapping, Resampler, encode_frames
    deploy = Path(__file__).resolve().parents[2] / "deploy"
    m = CanMapping.load(deploy / "loader.dbc", deploy / "can-mapping.toml")
    sim = simulate(Scenario("can", "experienced", "gravel", "short", duration=60, rate_hz=50,
                            seed=1))
    s = Samples(**{f: sim.columns[f].astype(float) for f in COLS})
    ours = encode_frames(s, m, {"ETC1": 50.0, "LOADER_HYD": 50.0, "ETC2": 10.0, "LFE": 20.0})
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


def _profile(sim):
    import tomllib

    from shared.profile import parse_profile
    return parse_profile(tomllib.loads(sim.machine.profile_toml()))


def _write_csv(s: Samples, path: Path) -> None:
    import duckdb
    arrays = {c: getattr(s, c) for c in COLS}
    arrays["lift_pressure"] = np.zeros(len(s))
    arrays["operator"] = s.operator
    con = duckdb.connect()
    con.register("sim", {c: arrays[c] for c in COLUMN_ORDER})
    con.execute(f"COPY (SELECT * FROM sim) TO '{path}' (FORMAT csv, HEADER)")
    con.close()


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = [name for name, ok in (("detector", fast.available()),
                                   ("matcher", matcher.available()),
                                   ("load", load.available())) if ok]
    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"numpy {np.__version__}, compiled cores: {', '.join(cores) or 'none'}")


def run(args: argparse.Namespace) -> int:
    prog = Progress(6, "bench")
    sim, hour = _hour()
    prof = _profile(sim)
    ten = _repeat(hour, 10)
    prog.update(1)
    res: dict[str, float | str] = {"machine": _machine()}

    def whole():
        ident = Identifier(prof)
        ident.update(ten)
        ident.flush()

    t = _best(whole, args.repeat)
    res["identify_loaded_msps"] = len(ten) / t / 1e6
    blocks = list(ten.chunks(BLOCK))   # as the identifier feeds its front end
    for compiled in ([True] if fast.available() else []) + [False]:
        def detect(compiled=compiled):
            fe = make_frontend(prof.identifier, prof.metres_per_shaft_rad, compiled)
            for b in blocks:
                fe.update(b)
            fe.flush()
        key = "events_compiled_msps" if compiled else "events_reference_msps"
        res[key] = len(ten) / _best(detect, args.repeat) / 1e6
    prog.update(2)
    chunks = list(hour.chunks(50))

    def streaming():
        ident = Identifier(prof)
        for c in chunks:
            ident.update(c)
        ident.flush()

    res["stream_1s_msps"] = len(hour) / _best(streaming, args.repeat) / 1e6
    prog.update(3)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.workdir or tmp)
        work.mkdir(parents=True, exist_ok=True)
        csv = work / "bench-10h-50hz.csv"
        if not csv.exists():
            _write_csv(ten, csv)
        proff = work / "bench.profile.toml"
        proff.write_text(sim.machine.profile_toml())
        cmd = [sys.executable, "-m", "agent.cli.main", "identify", str(csv), "--machine",
               str(proff)]

        def cli():
            subprocess.run(cmd, stdout=subprocess.DEVNULL, check=True)
        res["identify_csv_10h_s"] = _best(cli, args.repeat)
        # the same file read by DuckDB alone into numpy, in a child process as well: the
        # floor identify is measured against (it parses with DuckDB too)
        bare = [sys.executable, "-c", "import sys, duckdb; duckdb.connect().execute("
                "'SELECT * FROM read_csv(?, header = true)', [sys.argv[1]]).fetchnumpy()",
                str(csv)]

        def duck():
            subprocess.run(bare, stdout=subprocess.DEVNULL, check=True)
        res["duckdb_read_csv_10h_s"] = _best(duck, args.repeat)
        res["csv_rows"] = len(ten)
        res["csv_mb"] = round(csv.stat().st_size / 1e6, 1)
    prog.update(4)
    out = subprocess.run([sys.executable, "-m", "agent.cli.bench", "10"],
                         capture_output=True, text=True, check=True).stdout
    marks = json.loads(out)["marks"]
    for h in ("1", "10"):
        res[f"stream_{h}h_rss_mb"] = marks[h]["rss_mb"]
        res[f"stream_{h}h_state_kb"] = marks[h]["state_kb"]
    prog.update(6)
    if args.live > 0:
        res.update(live_agent(args.live))
    try:
        res.update(can_bench())
    except ImportError:
        pass                                  # without the [can] extra
    prog.close()
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"machine: {res['machine']}\n")
    rows = [
        ("identification, loaded 10-h 50 Hz log", f"{res['identify_loaded_msps']:.1f} M samples/s"),
        ("  event detection alone, compiled",
         f"{res.get('events_compiled_msps', 0):.1f} M samples/s"),
        ("  event detection alone, numpy reference",
         f"{res['events_reference_msps']:.1f} M samples/s"),
        ("streaming in 1-s chunks (50 samples)", f"{res['stream_1s_msps']:.2f} M samples/s"),
        (f"identify on the 10-h CSV ({res['csv_rows']:,} rows, {res['csv_mb']} MB)",
         f"{res['identify_csv_10h_s']:.2f} s wall"),
        ("  DuckDB's bare read of the same CSV into numpy",
         f"{res['duckdb_read_csv_10h_s']:.2f} s wall "
         f"(identify {res['identify_csv_10h_s'] / res['duckdb_read_csv_10h_s']:.2f}x)"),
        ("streaming 1-s chunks: RSS after 1 hour",
         f"{res['stream_1h_rss_mb']} MB (identifier state {res['stream_1h_state_kb']} kB)"),
        ("streaming 1-s chunks: RSS after 10 hours",
         f"{res['stream_10h_rss_mb']} MB (identifier state {res['stream_10h_state_kb']} kB)"),
    ]
    if "live_rss_mb" in res:
        rows += [("live agent at 50 Hz (stdin source): peak RSS", f"{res['live_rss_mb']} MB"),
                 ("live agent: RSS growth after start-up",
                  f"{res['live_rss_growth_mb_per_min']:+.2f} MB/min"),
                 ("live agent at 50 Hz: CPU", f"{res['live_cpu_pct']:.2f} % of one core"),
                 ("live agent: cycles delivered while measured",
                  f"{res['live_cycles']} (collector on loopback)"),
                 ("live: cycle end -> row committed, median",
                  f"{res['live_latency_s']} s"),
                 ("live: event decided -> status received, median / p95",
                  f"{res['status_lag_ms']} / {res['status_lag_p95_ms']} ms "
                  f"({res['status_n']} events)"),
                 ("live: event stamp -> decided, median / max",
                  f"{res['decision_delay_s']} / {res['decision_delay_max_s']} s")]
    if "can_cpu_pct" in res:
        rows.append((f"CAN decode + resample, full 500 kbit/s bus "
                     f"({res['can_frames_per_s']} frames/s)",
                     f"{res['can_cpu_pct']:.2f} % of one core"))
    w = max(len(a) for a, _ in rows)
    print("\n".join(f"{a:<{w}}  {b}" for a, b in rows))
    return 0


if __name__ == "__main__":  # child process of the memory benchmark
    _stream_child(int(sys.argv[1]))
