"""``loader-agent identify LOG --machine PROFILE``: cycles of one log as JSON Lines."""

from __future__ import annotations

import argparse
import sys

import msgspec

from agent.cli.common import Progress
from agent.cycles.patterns import load_patterns
from agent.identifier import Identifier
from agent.source.logfile import read_log
from agent.summary import format_summary, summarize
from shared.profile import load_profile

HELP = "identify the work cycles in one sensor log (JSON Lines on stdout)"
DESCRIPTION = """\
Identify short loading, long loading, cleaning and dormant cycles in a sensor
log (CSV or Parquet, columns as in docs/log-format.md) of the machine described by
PROFILE (TOML). Prints one JSON object per cycle, in time order:
kind, start, end, events, distance (m), load (t), fuel (l), and extras, among them
load_sd (t): one standard deviation of load, from the spread of the pressure samples
used, the calibration's leave-one-out error (10% of max_load for an uncalibrated load
model) and x2 per edit of an approximate match. --summary gives tonnes and t/h with a
90% band (+- 1.645 x the root-sum-square of the cycles' load_sd).

example:
  loader-agent identify shift.csv --machine L120H-0042.toml
  loader-agent identify shift.parquet --machine m.toml --summary
  zcat shift.csv.gz | loader-agent identify - --machine m.toml
"""

CHUNK_ROWS = 1 << 16


def add_parser(sub) -> None:
    p = sub.add_parser("identify", help=HELP, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", help="sensor log, .csv or .parquet; - reads a CSV log from "
                               "standard input")
    p.add_argument("--machine", required=True, metavar="PROFILE",
                   help="machine profile TOML (id, max_load, metres_per_shaft_rad, load model)")
    p.add_argument("--patterns", metavar="FILE",
                   help="cycle pattern file (TOML), or 'paper' for the paper's figures 6-8 "
                        "(default: the built-in patterns)")
    add_can_options(p)
    p.add_argument("--summary", action="store_true",
                   help="print a usage summary (time share per kind, cycles/h, t/h, t/l, "
                        "per operator) instead of the cycles")
    p.add_argument("--json", action="store_true", help="with --summary: print it as JSON")
    p.add_argument("--health", metavar="FILE",
                   help="write the sensor-health findings to FILE as JSON Lines (signal, "
                        "fault, start, end, detail; docs/health.md); each is also logged "
                        "on stderr when found")
    p.set_defaults(run=run)


def add_can_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("CAN logs (.log, .asc, .blf)")
    g.add_argument("--dbc", metavar="FILE", help="DBC of the bus (e.g. deploy/loader.dbc)")
    g.add_argument("--can-map", metavar="FILE",
                   help="DBC signals -> log columns (e.g. deploy/can-mapping.toml)")
    m = p.add_argument_group("MDF4 measurement files (.mf4)")
    m.add_argument("--mdf-map", metavar="FILE",
                   help="MDF channels -> log columns (e.g. deploy/mdf-mapping.toml)")


def load_samples(args: argparse.Namespace):
    """A sensor log, a CAN log decoded with --dbc and --can-map, or an MDF4 file read
    with --mdf-map."""
    from pathlib import Path

    from agent.source import CAN_SUFFIXES, MDF_SUFFIXES
    if Path(args.log).suffix.lower() in MDF_SUFFIXES:
        if not args.mdf_map:
            raise ValueError(f"{args.log}: an MDF file needs --mdf-map")
        from agent.source.mdf import read_mdf
        return read_mdf(args.log, args.mdf_map)
    if Path(args.log).suffix.lower() in CAN_SUFFIXES:
        if not (args.dbc and args.can_map):
            raise ValueError(f"{args.log}: a CAN log needs --dbc and --can-map")
        from agent.source.can import CanMapping, read_can_log
        return read_can_log(args.log, CanMapping.load(args.dbc, args.can_map))
    if args.log == "-":
        return _read_stdin()
    return read_log(args.log)


def _read_stdin():
    """A CSV log from standard input (copied to a temporary file for the reader; errors
    name <stdin>, not that file)."""
    import shutil
    import tempfile
    if sys.stdin.isatty():
        raise ValueError("identify -: reads a CSV log from standard input, which is a "
                         "terminal (pipe a log in: ... | loader-agent identify - ...)")
    with tempfile.NamedTemporaryFile(suffix=".csv", prefix="stdin-") as tmp:
        shutil.copyfileobj(sys.stdin.buffer, tmp)
        tmp.flush()
        try:
            return read_log(tmp.name)
        except ValueError as e:
            raise type(e)(str(e).replace(tmp.name, "<stdin>")) from None


def write_findings(path: str, findings: list) -> None:
    """The findings as JSON Lines, one a line (- : standard error)."""
    from shared.files import replace_file
    enc = msgspec.json.Encoder()
    text = "".join(enc.encode(f).decode() + "\n" for f in findings)
    if path == "-":
        sys.stderr.write(text)
    else:
        replace_file(path, text.encode(), fsync=False)


def run(args: argparse.Namespace) -> int:
    profile = load_profile(args.machine)
    patterns = load_patterns(args.patterns)
    samples = load_samples(args)
    ident = Identifier(profile, patterns)
    enc = msgspec.json.Encoder()
    out = sys.stdout.buffer
    cycles = []
    prog = Progress(len(samples), "identify")
    done = 0
    for part in samples.chunks(CHUNK_ROWS):
        found = ident.update(part)
        done += len(part)
        prog.update(done)
        cycles += found
        if not args.summary:
            for c in found:
                out.write(enc.encode(c) + b"\n")
    found = ident.flush()
    prog.close()
    cycles += found
    if args.health:
        write_findings(args.health, ident.findings)
    if args.summary:
        s = summarize(samples, cycles, ident.findings)
        if args.json:
            out.write(msgspec.json.format(enc.encode(s)) + b"\n")
        else:
            out.write((format_summary(s) + "\n").encode())
    else:
        for c in found:
            out.write(enc.encode(c) + b"\n")
    out.flush()
    return 0
