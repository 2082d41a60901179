"""``loader-agent bench``: speed and memory of the identifier (figures in docs/evaluation.md).

The in-process figures are here; the live agent and the CAN decoder are measured in
agent/cli/bench_live.py."""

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
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from agent.cli.common import Progress
from agent.cycles import matcher
from agent.estimates import load
from agent.events import fast
from agent.events.frontend import make_frontend
from agent.identifier import BLOCK, Identifier
from agent.simulate.generate import Scenario, SimulatedLog, simulate
from shared import duck
from shared.profile import MachineProfile
from shared.signals import COLUMNS, LOG_COLUMNS, Samples

#: the figures, by name (the keys of --json)
Figures = dict[str, Any]

HELP = "measure identification speed and streaming memory (figures in docs/evaluation.md)"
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

def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help=HELP, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workdir", help="where to keep the 10-hour CSV (default: a temp dir)")
    p.add_argument("--repeat", type=int, default=3, help="runs per figure (best is kept)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--live", type=float, default=90.0, metavar="SECONDS",
                   help="how long to measure the live agent at 50 Hz (0: skip)")
    p.set_defaults(run=run)


def _hour(seed: int = 1) -> tuple[SimulatedLog, Samples]:
    sim = simulate(Scenario("bench", "experienced", "gravel", "mixed", duration=3600,
                            rate_hz=50, seed=seed))
    return sim, sim.samples()


def _repeat(s: Samples, hours: int) -> Samples:
    span = float(s.t[-1] - s.t[0]) + 0.02
    parts = []
    for k in range(hours):
        p = Samples.from_columns({f: getattr(s, f) for f in LOG_COLUMNS})
        p.t = s.t + k * span
        parts.append(p)
    return Samples.concat(parts)


def _best(fn: Callable[[], object], repeat: int) -> float:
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


def _profile(sim: SimulatedLog) -> MachineProfile:
    import tomllib

    from shared.profile import parse_profile
    return parse_profile(tomllib.loads(sim.machine.profile_toml()))


def _write_csv(s: Samples, path: Path) -> None:
    arrays = {c: getattr(s, c) for c in COLUMNS}
    arrays["lift_pressure"] = np.zeros(len(s))
    arrays["operator"] = None if s.operator is None else s.operator.text()
    con = duck.connect()
    con.register("sim", {c: arrays[c] for c in LOG_COLUMNS if c in arrays})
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
    res: Figures = {"machine": _machine()}
    res.update(_loaded(prof, ten, args.repeat))
    prog.update(2)
    res.update(_streaming(prof, hour, args.repeat))
    prog.update(3)
    res.update(_identify_csv(sim, ten, args.workdir, args.repeat))
    prog.update(4)
    res.update(_memory())
    prog.update(6)
    if args.live > 0:
        from agent.cli.bench_live import live_agent
        res.update(live_agent(args.live))
    try:
        from agent.cli.bench_live import can_bench
        res.update(can_bench())
    except ImportError:
        pass                                  # without the [can] extra
    prog.close()
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"machine: {res['machine']}\n")
    rows = _rows(res)
    w = max(len(a) for a, _ in rows)
    print("\n".join(f"{a:<{w}}  {b}" for a, b in rows))
    return 0


def _loaded(prof: MachineProfile, ten: Samples, repeat: int) -> Figures:
    """Identification of the loaded 10-hour log, and event detection alone (compiled
    where built, and the numpy reference), M samples/s."""
    res: Figures = {}

    def whole() -> None:
        ident = Identifier(prof)
        ident.update(ten)
        ident.flush()

    t = _best(whole, repeat)
    res["identify_loaded_msps"] = len(ten) / t / 1e6
    blocks = list(ten.chunks(BLOCK))   # as the identifier feeds its front end
    for compiled in ([True] if fast.available() else []) + [False]:
        def detect(compiled: bool = compiled) -> None:
            fe = make_frontend(prof.identifier, prof.metres_per_shaft_rad, compiled)
            for b in blocks:
                fe.update(b)
            fe.flush()
        key = "events_compiled_msps" if compiled else "events_reference_msps"
        res[key] = len(ten) / _best(detect, repeat) / 1e6
    return res


def _streaming(prof: MachineProfile, hour: Samples, repeat: int) -> Figures:
    """The hour streamed in 1-second chunks, M samples/s."""
    chunks = list(hour.chunks(50))

    def streaming() -> None:
        ident = Identifier(prof)
        for c in chunks:
            ident.update(c)
        ident.flush()

    return {"stream_1s_msps": len(hour) / _best(streaming, repeat) / 1e6}


def _identify_csv(sim: SimulatedLog, ten: Samples, workdir: str | None,
                  repeat: int) -> Figures:
    """`loader-agent identify` on the 10-hour CSV and DuckDB's bare read of it, s wall."""
    res: Figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(workdir or tmp)
        work.mkdir(parents=True, exist_ok=True)
        csv = work / "bench-10h-50hz.csv"
        if not csv.exists():
            _write_csv(ten, csv)
        proff = work / "bench.profile.toml"
        proff.write_text(sim.machine.profile_toml())
        cmd = [sys.executable, "-m", "agent.cli.main", "identify", str(csv), "--machine",
               str(proff)]

        def cli() -> None:
            subprocess.run(cmd, stdout=subprocess.DEVNULL, check=True)
        res["identify_csv_10h_s"] = _best(cli, repeat)
        # the same file read by DuckDB alone into numpy, in a child process as well: the
        # floor identify is measured against (it parses with DuckDB too)
        bare = [sys.executable, "-c", "import sys, duckdb; duckdb.connect().execute("
                "'SELECT * FROM read_csv(?, header = true)', [sys.argv[1]]).fetchnumpy()",
                str(csv)]

        def duck() -> None:
            subprocess.run(bare, stdout=subprocess.DEVNULL, check=True)
        res["duckdb_read_csv_10h_s"] = _best(duck, repeat)
        res["csv_rows"] = len(ten)
        res["csv_mb"] = round(csv.stat().st_size / 1e6, 1)
    return res


def _memory() -> Figures:
    """Resident memory and identifier state after 1 and 10 hours of streaming, in a
    child process."""
    out = subprocess.run([sys.executable, "-m", "agent.cli.bench", "10"],
                         capture_output=True, text=True, check=True).stdout
    marks = json.loads(out)["marks"]
    res: Figures = {}
    for h in ("1", "10"):
        res[f"stream_{h}h_rss_mb"] = marks[h]["rss_mb"]
        res[f"stream_{h}h_state_kb"] = marks[h]["state_kb"]
    return res


def _rows(res: Figures) -> list[tuple[str, str]]:
    """The figures as (what, value) rows of the printed table."""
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
    return rows


if __name__ == "__main__":  # child process of the memory benchmark
    _stream_child(int(sys.argv[1]))
