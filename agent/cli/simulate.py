"""``loader-agent simulate``: write realistic logs with ground truth."""

from __future__ import annotations

import argparse
import dataclasses
import logging

from agent.cli.common import Progress
from agent.simulate.faults import FAULTS, apply_fault, parse_fault
from agent.simulate.formats import FORMATS, write_format
from agent.simulate.generate import SCENARIO_SETS, Scenario, simulate, write_log
from agent.simulate.machine import FRICTION_LAWS
from agent.simulate.scenario import FLAGS, MATERIALS, MISSIONS, OPERATORS

HELP = "write simulated logs with ground truth (log, profile, truth)"
DESCRIPTION = """\
Simulate a wheel loader at work and write, into OUT:
  <name>.csv (or .parquet)  the sensor log (docs/log-format.md; with lift_pressure,
                            operator, and oil_temp with --oil-temp)
  <name>.log|.asc|.blf|.mf4 with --format candump|asc|blf|mf4: the same log as a CAN log
                            or an MDF4 file, with loader.dbc and can-mapping.toml (or
                            mdf-mapping.toml) beside it to read it back
  <name>.profile.toml       the machine profile (docs/machine-profile.md)
  <name>.truth.jsonl        the true cycles: kind, start, end, load, distance, and the
                            disturbance flags each cycle got
  <name>.known.csv          the weighed buckets, for loader-agent calibrate
  <name>.tickets.csv        with --tickets CUSTOMER: the weighbridge's tickets of the
                            trucks loaded (true tonnes, 1% scale noise, weighed 120-210 s
                            after the last bucket), for fleet-collector tickets import;
                            replay the log with the same --start-time

examples:
  loader-agent simulate --out sim --operator beginner --material shot_rock --mission short
  loader-agent simulate --out sim --mission long --rate 10 --max-load 8.5 --seed 7
  loader-agent simulate --out sim --flag stepwise_dump --flag rollback --flag-prob 0.7
  loader-agent simulate --out sim --format blf   # also sim/log.blf + its DBC and mapping
  loader-agent simulate --out sim --oil-temp 15 --warm-to 55 --duration 2700 \
      --operator calibration                 # a cold start: the oil warms up as it works
  loader-agent simulate --out sim --all      # the paper-like evaluation scenarios
  loader-agent simulate --out sim --all --set families
  loader-agent simulate --out sim --tickets acme --start-time 2026-03-02T06:00:00+01:00 \
      --load-bias 0.08                       # a machine whose load model reads 8% high
"""

log = logging.getLogger("agent.simulate")

#: t = 0 of a simulated log with tickets, unless --start-time says otherwise
TICKETS_START = "2026-03-02T06:00:00+00:00"


def add_parser(sub) -> None:
    p = sub.add_parser("simulate", help=HELP, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--name", default="log", help="file name stem (default: log)")
    p.add_argument("--operator", choices=[*sorted(OPERATORS), "calibration"],
                   default="experienced",
                   help="operating style (default: experienced); 'calibration' is a field "
                        "calibration run: normal cycles, buckets filled from about half to full")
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
    p.add_argument("--hydraulics", choices=["margin", "lineloss"], default="margin",
                   help="what the pressure sensor reads during a lift: margin = a "
                        "load-sensing pump's pressure, lineloss = the lift pressure plus "
                        "2-6 bar (default: margin)")
    p.add_argument("--oil-temp", type=float, default=None, metavar="C",
                   help="hydraulic oil temperature at the start (deg C): lift-cylinder "
                        "friction follows it, and the log gets an oil_temp column "
                        "(default: no friction, no column)")
    p.add_argument("--warm-to", type=float, default=None, metavar="C",
                   help="with --oil-temp: the oil warms toward this working temperature "
                        "during the run (a cold start)")
    p.add_argument("--warm-tau", type=float, default=900.0, metavar="S",
                   help="with --warm-to: the warm-up's time constant, s (default: 900; "
                        "within 5%% of the way after three)")
    p.add_argument("--friction", choices=FRICTION_LAWS, default="exponential",
                   help="with --oil-temp: how the lift friction falls as the oil warms, "
                        "both from about 14 bar at 5 C to 5 bar at 85 C: exponential = "
                        "steeply when cold, flattening when warm (as oil viscosity); "
                        "linear = by the same amount each degree (default: exponential)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--machine-id", help="machine id for the profile (default: drawn)")
    p.add_argument("--operator-id", help="operator column value (default: the style name)")
    p.add_argument("--format", choices=["csv", "parquet", *FORMATS], default="csv",
                   help="the log's format (default: csv); candump, asc, blf: a CAN log of "
                        "J1939 frames, mf4: an MDF4 file, each beside the CSV with the "
                        "DBC and mapping that read it back")
    p.add_argument("--tickets", metavar="CUSTOMER",
                   help="also write <name>.tickets.csv: weighbridge tickets of the trucks "
                        "loaded, for customer CUSTOMER")
    p.add_argument("--start-time", default=TICKETS_START, metavar="ISO",
                   help="with --tickets: the time of t = 0, to replay with (default: "
                        f"{TICKETS_START})")
    p.add_argument("--load-bias", type=float, default=0.0, metavar="FRACTION",
                   help="write the profile with its load model off by FRACTION (0.08: "
                        "every bucket reads 8%% high; default 0)")
    p.add_argument("--fault", action="append", default=[], metavar="NAME[@SECONDS]",
                   help="put a sensor or mapping fault into the log from SECONDS on "
                        "(default: a third of the way in), recorded in the truth file "
                        "(repeatable; docs/health.md): " + ", ".join(FAULTS))
    p.add_argument("--all", action="store_true",
                   help="write every evaluation scenario, one subdirectory each")
    p.add_argument("--set", dest="scenario_set", choices=sorted(SCENARIO_SETS), default="paper",
                   help="with --all: the scenarios of `evaluate --set` (default: paper)")
    p.set_defaults(run=run)


def _check_range(name: str, v: float, lo: float, hi: float) -> None:
    if v and not lo <= v <= hi:
        raise ValueError(f"--{name} must lie in {lo}-{hi}, got {v}")


def _check_oil(args: argparse.Namespace) -> None:
    for name in ("oil_temp", "warm_to"):
        v = getattr(args, name)
        if v is not None and not -40.0 <= v <= 120.0:
            raise ValueError(f"--{name.replace('_', '-')} must lie in -40-120 C, got {v}")
    if args.warm_to is not None and args.oil_temp is None:
        raise ValueError("--warm-to needs --oil-temp (the temperature the run starts at)")
    if not args.warm_tau > 0:
        raise ValueError(f"--warm-tau must be positive, got {args.warm_tau}")


def run(args: argparse.Namespace) -> int:
    _check_range("rate", args.rate, 10, 50)
    _check_range("max-load", args.max_load, 3, 10)
    if args.duration <= 0:
        raise ValueError(f"--duration must be positive, got {args.duration}")
    if not 0.0 <= args.flag_prob <= 1.0:
        raise ValueError(f"--flag-prob must lie in 0-1, got {args.flag_prob}")
    _check_oil(args)
    if args.all and (args.tickets or args.load_bias or args.fault):
        raise ValueError("--tickets, --load-bias and --fault are for one log, not with --all")
    faults = [parse_fault(f, args.duration) for f in args.fault]
    if args.all:
        scenarios = SCENARIO_SETS[getattr(args, "scenario_set", "paper")]
        prog = Progress(len(scenarios), "simulate")
        for k, sc in enumerate(scenarios):
            sc = dataclasses.replace(sc, seed=args.seed + k, duration=args.duration,
                                     rate_hz=args.rate, max_load=args.max_load)
            paths = write_log(simulate(sc), f"{args.out}/{sc.name.replace('/', '-')}",
                              args.name, "parquet" if args.format == "parquet" else "csv")
            log.info("wrote %s", paths["log"])
            prog.update(k + 1)
        prog.close()
        return 0
    sc = Scenario(name=args.name, operator=args.operator, material=args.material,
                  mission=args.mission, duration=args.duration, rate_hz=args.rate,
                  max_load=args.max_load, slope_roll=args.slope, seed=args.seed,
                  machine_id=args.machine_id, operator_id=args.operator_id,
                  flags=tuple(dict.fromkeys(args.flag)), flag_prob=args.flag_prob,
                  hydraulics=args.hydraulics, oil_temp=args.oil_temp, warm_to=args.warm_to,
                  warm_tau=args.warm_tau, friction=args.friction)
    if not -0.5 < args.load_bias < 0.5:
        raise ValueError(f"--load-bias must lie in (-0.5, 0.5), got {args.load_bias}")
    sim = simulate(sc)
    for name, at in faults:
        sim.truth.append(apply_fault(sim.columns, name, at, args.seed))
    paths = write_log(sim, args.out, args.name, "parquet" if args.format == "parquet"
                      else "csv")
    if args.format in FORMATS:
        extra = write_format(sim.samples(), args.format,
                             paths["log"].parent, args.name)
        how = (f"--mdf-map {extra['mdf_map']}" if "mdf_map" in extra else
               f"--dbc {extra['dbc']} --can-map {extra['can_map']}")
        print(f"wrote {extra['log']}; read it with loader-agent identify {extra['log']} "
              f"--machine {paths['profile']} {how}")
    if args.load_bias:
        from agent.simulate.tickets import biased_profile
        paths["profile"].write_text(biased_profile(paths["profile"].read_text(),
                                                   1 + args.load_bias), encoding="utf-8")
    if args.tickets:
        from agent.cli.replay import parse_time
        from agent.simulate.tickets import write_tickets
        from shared.ids import check_id
        check_id(args.tickets, "customer")
        tp = paths["log"].parent / f"{args.name}.tickets.csv"
        rows = write_tickets(sim.truth, tp, args.tickets, parse_time(args.start_time),
                             seed=args.seed)
        print(f"wrote {tp} ({len(rows)} tickets; replay with --start-time "
              f"{args.start_time})")
    print(f"wrote {paths['log']} ({len(sim.columns['t'])} samples at {sim.rate_hz:g} Hz, "
          f"{sim.machine.model} {sim.machine.max_load} t), {paths['profile']}, "
          f"{paths['truth']} ({len(sim.truth)} truth records)")
    return 0
