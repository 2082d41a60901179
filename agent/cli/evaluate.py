"""``loader-agent evaluate``: score the identifier against ground truth, like Table 1."""

from __future__ import annotations

import argparse
import dataclasses
import json
import tomllib
from pathlib import Path

import msgspec

from agent.cli.common import Progress
from agent.cycles.patterns import load_patterns
from agent.evaluate import PAPER_SETTINGS, Score, format_table, score
from agent.identifier import identify
from agent.simulate.generate import SCENARIO_SETS, simulate
from agent.simulate.machine import FRICTION_LAWS
from agent.source.logfile import read_log
from shared.profile import IdentifierParams, load_profile, parse_profile
from shared.signals import OperatorColumn, Samples

HELP = "score the identifier against ground truth (a table like the paper's Table 1)"
DESCRIPTION = """\
Without DIR: simulate the evaluation scenarios (3 operators x gravel/shot rock
short loading, 3 operators long loading, a mixed mission, a slope with roll-backs,
long carries with stops) with --seed, identify each and score it. --set families:
the disturbance families instead (cleanings emptied in steps, logs that start within
seconds, roll-backs on a slope each combined with one more disturbance, r either side
of psi, shaking across xi), with the recall per disturbance flag.
With DIR...: score logs written by `loader-agent simulate` (each DIR holding
<name>.csv|parquet, <name>.profile.toml, <name>.truth.jsonl).

A true cycle counts as detected when an identified cycle of the same kind overlaps
it with IoU >= 0.5. Also reported: false cycles, cycles invented in unspecified
or dormant stretches, bucket-load RMSE (% of max_load; for the paper's equations
(9)-(12) too), the short/long split accuracy and the median error of r on short
loading cycles.

exit status: 0, or 1 with --check when a target is missed
(detection >= 97% overall and >= 90% per scenario, false <= 2%, none invented,
load RMSE <= 5%, split >= 99%).
"""

_COLS = ("t", "shaft_speed", "direction", "gear", "lift_angle", "tilt_angle", "ls_pressure",
         "fuel_rate")


def add_parser(sub) -> None:
    p = sub.add_parser("evaluate", help=HELP, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dirs", nargs="*", metavar="DIR", help="simulated log directories")
    p.add_argument("--set", dest="scenario_set", choices=sorted(SCENARIO_SETS),
                   default="paper",
                   help="the simulated scenarios: 'paper' (shaped like Table 1, default) or "
                        "'families' (stepwise cleanings, quick starts, roll-backs on a slope "
                        "combined with one more disturbance each, r either side of psi, "
                        "shaking across xi); recall is reported per disturbance flag")
    p.add_argument("--seed", type=int, default=2026,
                   help="seed of the simulated scenarios (default: 2026, never used in tuning)")
    p.add_argument("--duration", type=float, default=1800.0, help="seconds per scenario")
    p.add_argument("--rate", type=float, default=0.0, help="force a sample rate (Hz)")
    p.add_argument("--hydraulics", choices=["margin", "lineloss"], default="margin",
                   help="what the simulated pressure sensor reads during a lift: a "
                        "load-sensing pump's pressure with its margin (default), or the "
                        "lift pressure plus a few bar of line loss")
    p.add_argument("--oil-temp", type=float, default=None, metavar="C",
                   help="simulate lift-cylinder friction at this oil temperature")
    p.add_argument("--friction", choices=FRICTION_LAWS, default="exponential",
                   help="with --oil-temp: how that friction falls as the oil warms "
                        "(loader-agent simulate --help; default: exponential)")
    p.add_argument("--name", default="log", help="file stem inside each DIR")
    p.add_argument("--patterns", metavar="FILE", help="pattern file, or 'paper'")
    p.add_argument("--baseline", choices=["paper"],
                   help="score the method as published instead: figures 6-8 and the "
                        "detector extensions off (see agent.evaluate.PAPER_SETTINGS)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--check", action="store_true", help="exit 1 if a target is missed")
    p.add_argument("--faults", action="store_true",
                   help="score the sensor-health checks instead (docs/health.md): each log "
                        "identified healthy (every finding false) and with each fault of "
                        "`simulate --fault` from a third of the way in: flagged, delay, "
                        "estimates nulled; with --check, exit 1 unless every fault is "
                        "flagged on >= 95%% of logs within 300 s and no healthy log has a "
                        "finding")
    p.set_defaults(run=run)


def _paper_loads(samples: Samples, profile, patterns):
    """Loads by the paper's equations (9)-(12) alone, for the comparison line."""
    prof = msgspec.structs.replace(
        profile, identifier=msgspec.structs.replace(profile.identifier, load_method="paper"))
    return identify(samples, prof, patterns)


def _cases(args):
    if args.dirs:
        for d in args.dirs:
            d = Path(d)
            logf = next((d / f"{args.name}.{ext}" for ext in ("csv", "parquet")
                         if (d / f"{args.name}.{ext}").exists()), d / f"{args.name}.csv")
            samples = read_log(logf)
            profile = load_profile(d / f"{args.name}.profile.toml")
            with (d / f"{args.name}.truth.jsonl").open() as fh:
                truth = [json.loads(line) for line in fh if line.strip()]
            truth = [r for r in truth if r.get("kind") != "fault"]   # simulate --fault
            yield d.name, samples, profile, truth
        return
    for k, sc in enumerate(SCENARIO_SETS[getattr(args, "scenario_set", "paper")]):
        sc = dataclasses.replace(sc, seed=args.seed + k, duration=args.duration,
                                 rate_hz=args.rate,
                                 hydraulics=getattr(args, "hydraulics", "margin"),
                                 oil_temp=getattr(args, "oil_temp", None),
                                 friction=getattr(args, "friction", "exponential"))
        sim = simulate(sc)
        c = sim.columns
        samples = Samples(**{f: c[f].astype(float) for f in _COLS},
                          operator=OperatorColumn.of(c["operator"]))
        profile = parse_profile(tomllib.loads(sim.machine.profile_toml()), sc.name)
        yield sc.name, samples, profile, sim.truth


def _with(profile, overrides):
    if not overrides:
        return profile
    return msgspec.structs.replace(
        profile, identifier=msgspec.structs.replace(profile.identifier, **overrides))


def run_faults(args: argparse.Namespace) -> int:
    from agent.evaluate_health import FaultScore, fault_run, format_faults, healthy_run
    from agent.simulate.faults import FAULTS
    from shared.signals import COLUMNS
    scores = {f: FaultScore(f) for f in FAULTS}
    false_healthy, healthy, false_faulty = 0, 0, 0
    n = len(args.dirs) or len(SCENARIO_SETS[getattr(args, "scenario_set", "paper")])
    prog = Progress(n, "evaluate")
    for i, (_name, samples, profile, _truth) in enumerate(_cases(args)):
        cols = {c: getattr(samples, c) for c in COLUMNS}
        false_healthy += len(healthy_run(cols, profile))
        healthy += 1
        at = float(samples.t[-1] - samples.t[0]) / 3 if len(samples) else 0.0
        for f in FAULTS:
            false_faulty += len(fault_run(cols, profile, f, at, scores[f], args.seed + i))
        prog.update(i + 1)
    prog.close()
    rows = list(scores.values())
    ok = false_healthy == 0 and all(
        sum(d <= 300.0 for d in s.delays) >= 0.95 * s.runs for s in rows)
    if args.json:
        print(json.dumps({
            "faults": {s.fault: {"runs": s.runs, "flagged": s.flagged, "delays": s.delays,
                                 "loads": s.loads, "loads_null": s.loads_null,
                                 "distances": s.distances,
                                 "distances_null": s.distances_null} for s in rows},
            "false_healthy": false_healthy, "healthy_logs": healthy,
            "false_faulty": false_faulty, "targets_met": ok}, indent=2))
    else:
        print(format_faults(rows, false_healthy, healthy, false_faulty))
        print(f"targets              {'met' if ok else 'MISSED'}")
    return 1 if (args.check and not ok) else 0


def run(args: argparse.Namespace) -> int:
    if getattr(args, "faults", False):
        return run_faults(args)
    baseline = getattr(args, "baseline", None) == "paper"
    patterns = load_patterns("paper" if baseline else args.patterns)
    overrides = PAPER_SETTINGS if baseline else {}
    scores: list[Score] = []
    total, paper = Score("all"), Score("all")
    n = len(args.dirs) or len(SCENARIO_SETS[getattr(args, "scenario_set", "paper")])
    prog = Progress(n, "evaluate")
    for i, (name, samples, profile, truth) in enumerate(_cases(args)):
        profile = _with(profile, overrides)
        cycles = identify(samples, profile, patterns)
        s = score(name, cycles, truth, profile.max_load)
        scores.append(s)
        total.merge(s)
        pc = _paper_loads(samples, profile, patterns)
        paper.merge(score(name, pc, truth, profile.max_load))
        prog.update(i + 1)
    prog.close()
    ok = (total.detection() >= 0.97 and min(s.detection() for s in scores) >= 0.90
          and total.false_rate() <= 0.02 and total.invented == 0
          and total.load_rmse() <= 0.05 and total.split_accuracy() >= 0.99)
    if args.json:
        print(json.dumps({
            "scenarios": [{"name": s.name, "true": s.true, "found": s.found,
                           "detection": s.detection(), "false": s.false,
                           "invented": s.invented, "load_rmse": s.load_rmse()} for s in scores],
            "detection": total.detection(), "worst": min(s.detection() for s in scores),
            "false_rate": total.false_rate(), "invented": total.invented,
            "load_rmse": total.load_rmse(), "load_rmse_paper": paper.load_rmse(),
            "split_accuracy": total.split_accuracy(), "targets_met": ok,
            "r_median_error_short_m": total.r_median_error("short_loading"),
            "flags": {f: {"true": total.flag_true[f], "found": total.flag_found[f],
                          "recall": total.flag_recall(f)} for f in sorted(total.flag_true)},
            "defaults": msgspec.to_builtins(IdentifierParams()),
        }, indent=2))
    else:
        print(format_table(scores, total, paper))
        print(f"targets              {'met' if ok else 'MISSED'}")
    return 1 if (args.check and not ok) else 0
