"""The README's main job on a built-in default: a small simulated fleet, identified
machine by machine, ending with each machine's usage profile.

    python -m agent.demo [--out DIR] [--duration SECONDS]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agent.cli.common import Progress
from agent.identifier import identify
from agent.simulate.generate import Scenario, simulate, write_log
from agent.source.logfile import read_log
from agent.summary import format_summary, summarize
from shared.profile import load_profile

#: Two customers of distinct usage, two machines each.
FLEET = [
    ("acme-quarry", Scenario("acme-1", "experienced", "shot_rock", "short", seed=1,
                             machine_id="L120-ACME-1", operator_id="anna")),
    ("acme-quarry", Scenario("acme-2", "beginner", "shot_rock", "short", seed=2,
                             machine_id="L120-ACME-2", operator_id="bert")),
    ("gravel-co", Scenario("gc-1", "intermediate", "gravel", "long", seed=3,
                           machine_id="L90-GC-1", operator_id="carl")),
    ("gravel-co", Scenario("gc-2", "experienced", "gravel", "mixed", seed=4,
                           machine_id="L90-GC-2", operator_id="dora")),
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m agent.demo", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="demo", help="working directory (default: ./demo)")
    ap.add_argument("--duration", type=float, default=1800.0, help="seconds per machine")
    args = ap.parse_args(argv)
    out = Path(args.out)
    prog = Progress(len(FLEET), "simulate and identify")
    reports = []
    for i, (customer, sc) in enumerate(FLEET):
        sc = Scenario(**{**sc.__dict__, "duration": args.duration})
        paths = write_log(simulate(sc), out / customer / sc.machine_id, "log")
        samples, profile = read_log(paths["log"]), load_profile(paths["profile"])
        cycles = identify(samples, profile)
        reports.append((customer, profile, summarize(samples, cycles)))
        prog.update(i + 1)
    prog.close()
    for customer, profile, summary in reports:
        print(f"\n=== customer {customer}, machine {profile.id} ({profile.model}, "
              f"{profile.max_load} t) ===")
        print(format_summary(summary))
    print(f"\nlogs, profiles and ground truth are in {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
