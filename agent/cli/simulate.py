"""``loader-agent simulate``: write realistic logs with ground truth."""

from __future__ import annotations

import argparse
import dataclasses
import logging

from agent.cli.common import Progress
from agent.simulate.generate import SCENARIO_SETS, Scenario, simulate, write_log
from agent.simulate.scenario import FLAGS, MATERIALS, MISSIONS, OPERATORS

HELP = "write simulated logs with ground truth (log, profile, truth)"
DESCRIPTION = """\
Simulate a wheel loader at work and write, into OUT:
  <name>.csv (or .parquet)  the sensor log (README "Input handling"; with lift_pressure,
                            operator)
  <name>.profile.toml       the machine profile (README "Parameters and defaults")
  <name>.truth.jsonl        the true cycles: kind, start, end, load, distance, and the
                            disturbance flags each cycle got

examples:
  loader-agent simulate --out sim --operator beginner --material shot_rock --mission short
  loader-agent simulate --out sim --mission long --rate 10 --max-load 8.5 --seed 7
  loader-agent simulate --out sim --flag stepwise_dump --flag rollback --flag-prob 0.7
  loader-agent simulate --out sim --all      # the paper-like evaluation scenarios
  loader-agent simulate --out sim --all --set families
"""

log = logging.getLogger("agent.simulate")


def add_parser(sub) -> None:
    p = sub.add_parser("simulate", help=HELP, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--name", default="log", help="file name stem (default: log)")
    p.add_argument("--operator", choices=sorted(OPERATORS), default="experienced")
    p.add_argument("--material", choices=sorted(MATERIALS), default="gravel")
    p.add_argument("--mission", choices=MISSIONS, default="short",
                   help="short: truck loading; long: load & carry; mixed: both; rehandle: "
                        "a few buckets, long waits; medium: carries with r of 22-38 m; "
                        "cleanup: a truck, then the site cleaned")
    p.add_argument("--duration", type=float, default=1800.0, help="seconds (default: 1800)")
    p.add_argument("--rate", type=float, default=0.0,
                   help="sample rate in Hz, 10-50 (default: drawn from 10/20/25/50)")
    p.add_argument("--max-load", type=float, default=0.0,
                   help="rated payload in tonnes, 3-10 (default: drawn)")
    p.add_argument("--slope", type=float, default=0.0,
                   help="probability of rolling back from the pile with forward selected")
    p.add_argument("--flag", action="append", choices=list(FLAGS), default=[],
                   help="add a disturbance (repeatable): " + ", ".join(FLAGS))
    p.add_argument("--flag-prob", type=float, default=0.5,
                   help="probability of each --flag per cycle (default: 0.5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--machine-id", help="machine id for the profile (default: drawn)")
    p.add_argument("--operator-id", help="operator column value (default: the style name)")
    p.add_argument("--format", choices=["csv", "parquet"], default="csv")
    p.add_argument("--all", action="store_true",
                   help="write every evaluation scenario, one subdirectory each")
    p.add_argument("--set", dest="scenario_set", choices=sorted(SCENARIO_SETS), default="paper",
                   help="with --all: the scenarios of `evaluate --set` (default: paper)")
    p.set_defaults(run=run)


def _check_range(name: str, v: float, lo: float, hi: float) -> None:
    if v and not lo <= v <= hi:
        raise ValueError(f"--{name} must lie in {lo}-{hi}, got {v}")


def run(args: argparse.Namespace) -> int:
    _check_range("rate", args.rate, 10, 50)
    _check_range("max-load", args.max_load, 3, 10)
    if args.duration <= 0:
        raise ValueError(f"--duration must be positive, got {args.duration}")
    if not 0.0 <= args.flag_prob <= 1.0:
        raise ValueError(f"--flag-prob must lie in 0-1, got {args.flag_prob}")
    if args.all:
        scenarios = SCENARIO_SETS[getattr(args, "scenario_set", "paper")]
        prog = Progress(len(scenarios), "simulate")
        for k, sc in enumerate(scenarios):
            sc = dataclasses.replace(sc, seed=args.seed + k, duration=args.duration,
                                     rate_hz=args.rate, max_load=args.max_load)
            paths = write_log(simulate(sc), f"{args.out}/{sc.name.replace('/', '-')}",
                              args.name, args.format)
            log.info("wrote %s", paths["log"])
            prog.update(k + 1)
        prog.close()
        return 0
    sc = Scenario(name=args.name, operator=args.operator, material=args.material,
                  mission=args.mission, duration=args.duration, rate_hz=args.rate,
                  max_load=args.max_load, slope_roll=args.slope, seed=args.seed,
                  machine_id=args.machine_id, operator_id=args.operator_id,
                  flags=tuple(dict.fromkeys(args.flag)), flag_prob=args.flag_prob)
    sim = simulate(sc)
    paths = write_log(sim, args.out, args.name, args.format)
    print(f"wrote {paths['log']} ({len(sim.columns['t'])} samples at {sim.rate_hz:g} Hz, "
          f"{sim.machine.model} {sim.machine.max_load} t), {paths['profile']}, "
          f"{paths['truth']} ({len(sim.truth)} truth records)")
    return 0
