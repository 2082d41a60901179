"""``loader-agent``: the on-board agent's command line."""

from __future__ import annotations

import argparse
import sys

from agent.cli import bench, calibrate, evaluate, identify, replay, run, simulate
from shared.cli import add_diagnostics, add_version, parse, run_command

DESCRIPTION = """\
On-board wheel-loader agent: identifies work cycles (short loading, long
loading, cleaning, dormant) online from production sensors, estimates loaded
distance, bucket load and fuel per cycle.

start here:
  loader-agent simulate --out sim          # a simulated log with ground truth
  loader-agent identify sim/log.csv --machine sim/log.profile.toml
  loader-agent evaluate                    # accuracy against ground truth
"""

EPILOG = """\
exit status: 0 success; 1 `evaluate --check` missed a target; 2 bad input or a
setting to fix (one "error: ..." line on stderr naming the file, column and row, or
the endpoint: e.g. --connect with a malformed endpoint or a port outside 1-65535);
3 internal error (logged; --debug shows the traceback); 4 `replay --timeout` ran
out before the collector acknowledged everything (unreachable or down; the rest
stays in the spool); 130 interrupted.
"""

SUBCOMMANDS = [identify, calibrate, replay, run, simulate, evaluate, bench]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="loader-agent", description=DESCRIPTION, epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_version(p)
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for mod in SUBCOMMANDS:
        mod.add_parser(sub)
    add_diagnostics(p)
    return p


def main(argv: list[str] | None = None) -> int:
    return run_command(parse(build_parser(), argv), logger="agent")


if __name__ == "__main__":
    sys.exit(main())
