"""``loader-agent calibrate LOG --machine PROFILE --known KNOWN --out NEW_PROFILE``."""

from __future__ import annotations

import argparse
import datetime as dt
import logging
import sys
from pathlib import Path

import msgspec

from agent.calibrate import fit, pair, read_known
from agent.cycles.patterns import load_patterns
from agent.identifier import identify
from shared.profile import dump_profile, load_profile, parse_profile

HELP = "fit the machine's load model to buckets of known weight (field calibration)"
DESCRIPTION = """\
Fit the load model of the machine in PROFILE to buckets weighed in the field and write
the result to NEW_PROFILE (the same machine; its [load_model] a and b fitted, and a
[load_model.fitted] table saying when, on how many buckets and how well).

Field procedure: warm the machine up to its working oil temperature (lift friction
changes with it: a calibration at 50 C holds 3% of max_load and 1.5% of tonnage from
about 40 to 60 C, one in cold oil does not), then run 10-12 normal loading cycles into
a hauler on a scale (or weigh each bucket), some buckets part-filled so the loads span
at least 40% of max_load; record the sensor log (LOG) and note each bucket's
approximate start and end (the log's time base; a second or two either way is fine) and
its load in KNOWN, a CSV file with the header start,end,load (s, s, t).

Each weighed bucket is paired with the loading cycle its span covers most; equation
(8), load = a * p + b, is fitted to the identifier's own pressure estimate p of those
cycles. A table per bucket (weighed, before, fitted, residual, leave-one-out residual)
and the overall RMSE go to stderr. The leave-one-out RMSE becomes the model's error in
each cycle's load uncertainty (load_sd) from then on.

errors (exit 2): a span holding no loading cycle or two; fewer than 4 buckets; loads
spanning less than 40% of max_load; an outlier (a bucket the others predict far off).

example:
  loader-agent calibrate weigh.csv --machine m.toml --known buckets.csv --out m.cal.toml
"""

log = logging.getLogger("agent.calibrate")


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help=HELP, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", help="the calibration run's sensor log, .csv or .parquet")
    p.add_argument("--machine", required=True, metavar="PROFILE", help="machine profile TOML")
    p.add_argument("--known", required=True, metavar="KNOWN",
                   help="CSV of the weighed buckets: start,end,load (s, s, t)")
    p.add_argument("--out", required=True, metavar="NEW_PROFILE",
                   help="where to write the calibrated profile")
    p.add_argument("--patterns", metavar="FILE", help="cycle pattern file, or 'paper'")
    from agent.cli.identify import add_can_options
    add_can_options(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from agent.cli.identify import load_samples
    profile = load_profile(args.machine)
    buckets = read_known(args.known)
    cycles = identify(load_samples(args), profile, load_patterns(args.patterns))
    paired = pair(buckets, cycles)
    f = fit(buckets, paired, profile.max_load)
    print(f"{'bucket':<28} {'weighed t':>9} {'before t':>9} {'fitted t':>9} {'resid t':>8} "
          f"{'loo t':>7}", file=sys.stderr)
    for bk, c, fitted, loo in zip(buckets, paired, f.fitted, f.loo, strict=True):
        before = "-" if c.load is None else f"{c.load:.2f}"
        print(f"{bk.name():<28} {bk.load:>9.2f} {before:>9} {fitted:>9.2f} "
              f"{bk.load - fitted:>+8.2f} {loo:>+7.2f}", file=sys.stderr)
    print(f"a = {f.a:.6g} t/bar, b = {f.b:.4g} t; RMSE {f.rmse:.3f} t "
          f"({f.rmse / profile.max_load:.1%} of max_load), leave-one-out "
          f"{f.loo_rmse:.3f} t", file=sys.stderr)
    model = msgspec.structs.replace(
        profile.load_model, a=round(f.a, 8), b=round(f.b, 6), fitted=(
            ("date", dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")),
            ("buckets", len(buckets)), ("rmse_t", round(f.rmse, 4)),
            ("loo_rmse_t", round(f.loo_rmse, 4)),
            ("pressure_bar", [round(float(f.pressure.min()), 1),
                              round(float(f.pressure.max()), 1)]),
            ("log", Path(args.log).name)))
    text = dump_profile(msgspec.structs.replace(profile, load_model=model))
    import tomllib
    parse_profile(tomllib.loads(text), args.out)      # what is written reads back
    try:
        Path(args.out).write_text(text, encoding="utf-8")
    except OSError as e:
        raise ValueError(f"{args.out}: cannot write: {e.strerror}") from None
    log.info("wrote %s", args.out)
    return 0
