"""The README's main job on a built-in default: a local collector, a small simulated
fleet of two customers delivering through real agents, and the usage profiles.

    python -m tools.demo [--out DIR] [--duration SECONDS]

Starts ``fleet-collector serve`` on a free loopback port, simulates four machines
(a quarry loading trucks with shot rock, a gravel pit doing load & carry), runs one
``loader-agent replay`` per machine, then prints each machine's usage profile from
the fleet database and stops the collector.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

from agent.cli.common import Progress
from agent.simulate.generate import Scenario, simulate, write_log
from collector.cli.common import format_result
from collector.publish.report import build_report
from collector.query.run import run_sql

FLEET = [
    ("acme-quarry", Scenario("acme-1", "experienced", "shot_rock", "short", seed=1,
                             machine_id="L120-ACME-1", operator_id="anna", max_load=6.0)),
    ("acme-quarry", Scenario("acme-2", "beginner", "shot_rock", "short", seed=2,
                             machine_id="L120-ACME-2", operator_id="bert", max_load=6.0)),
    ("gravel-co", Scenario("gc-1", "intermediate", "gravel", "long", seed=3,
                           machine_id="L90-GC-1", operator_id="carl", max_load=4.5)),
    ("gravel-co", Scenario("gc-2", "experienced", "gravel", "mixed", seed=4,
                           machine_id="L90-GC-2", operator_id="dora", max_load=4.5)),
]

#: the demo's table: machine_profile's own figures (the view every face reads), rounded
#: for the screen; the names are the view's (docs/database.md)
PROFILE_SQL = """
SELECT customer_id AS customer, machine_id AS machine, round(operating_h, 2) AS operating_h,
       round(100 * short_share, 1) AS "short %", round(100 * long_share, 1) AS "long %",
       round(100 * cleaning_share, 1) AS "cleaning %", round(100 * idle_share, 1) AS "idle %",
       round(loads_per_h, 1) AS loads_per_h, round(load_mean, 2) AS load_mean,
       round(tonnes_per_h, 1) AS tonnes_per_h, round(tonnes_per_l, 1) AS tonnes_per_l
FROM machine_profile ORDER BY customer, machine
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.demo", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="demo", help="working directory (default: ./demo)")
    ap.add_argument("--duration", type=float, default=3600.0,
                    help="seconds of work per machine (default: one hour)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    db = out / "fleet.duckdb"
    for f in (db, *(Path(str(db) + ext) for ext in (".wal", ".commits", ".collector.json"))):
        f.unlink(missing_ok=True)
    # a fresh fleet: the machines' spools go with the database (kept, a spool would send
    # an earlier run's summaries to the new collector again, in that run's schema)
    for spool in out.glob("*/*/spool"):
        shutil.rmtree(spool)
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    prog = Progress(len(FLEET) + 2, "demo")
    logs = []
    for i, (customer, sc) in enumerate(FLEET):
        sc = Scenario(**{**sc.__dict__, "duration": args.duration})
        logs.append((customer, write_log(simulate(sc), out / customer / str(sc.machine_id), "log")))
        prog.update(i + 1)
    col_log = (out / "collector.log").open("wb")
    collector = subprocess.Popen([sys.executable, "-m", "collector.cli", "serve", "--db",
                                  str(db), "--listen", endpoint], stdout=col_log,
                                 stderr=subprocess.STDOUT)
    agents = []
    try:
        for customer, paths in logs:
            spool = paths["log"].parent / "spool"
            agents.append(subprocess.Popen(
                [sys.executable, "-m", "agent.cli.main", "replay", str(paths["log"]),
                 "--machine", str(paths["profile"]), "--customer", customer, "--connect",
                 endpoint, "--spool", str(spool), "--timeout", "120"],
                stdout=subprocess.DEVNULL, stderr=(out / "agents.log").open("ab")))
        codes = [a.wait(180) for a in agents]
        prog.update(len(FLEET) + 1)
        if any(codes):
            print(f"error: an agent failed (exit codes {codes}); see {out}/agents.log",
                  file=sys.stderr)
            return 1
        res = run_sql(str(db), PROFILE_SQL)
        prog.close()
        if res.error:
            print(f"error: {res.error}", file=sys.stderr)
            return 1
        n = run_sql(str(db), "SELECT count(*) FROM cycles").rows[0][0]
        print(f"collector on {endpoint} stored {n} cycles from {len(FLEET)} machines "
              f"in {db}\n")
        print("usage profile per machine (share of time per activity, productivity):\n")
        print(format_result(res, "table"))
        recs = run_sql(str(db), "SELECT customer_id AS customer, machine_id AS machine, "
                                "option FROM recommendations ORDER BY customer, machine, "
                                "weight DESC")
        print("\nconfiguration recommendations (fleet-collector match --customer ID explains "
              "each):\n")
        print(format_result(recs, "table"))
        reports = [build_report(lambda q: run_sql(str(db), q), c, out / "reports" / c)
                   for c in sorted({c for c, _ in FLEET})]
        print("\nreports: " + ", ".join(str(r) for r in reports))
        print(f"\nquery it yourself:\n  fleet-collector sql --db {db} "
              "\"SELECT * FROM machine_profile\"\n"
              f"  fleet-collector match --db {db} --customer gravel-co")
        return 0
    finally:
        for a in agents:
            if a.poll() is None:
                os.kill(a.pid, signal.SIGKILL)
        if collector.poll() is None:
            os.kill(collector.pid, signal.SIGTERM)
            try:
                collector.wait(30)
            except subprocess.TimeoutExpired:
                os.kill(collector.pid, signal.SIGKILL)


if __name__ == "__main__":
    sys.exit(main())
