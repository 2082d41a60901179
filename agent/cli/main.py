"""``loader-agent``: the on-board agent's command line."""

from __future__ import annotations

import argparse
import importlib
import sys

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

#: the subcommands (modules of agent.cli), in the order --help lists them
SUBCOMMANDS = ("identify", "calibrate", "replay", "run", "simulate", "evaluate", "bench")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole command line, or with ``only`` just that subcommand's part of it.

    A subcommand's module is imported only to add its part, so `identify` does not load
    the simulator, the fleet link and the rest (a tenth of a second of every run).
    """
    p = argparse.ArgumentParser(prog="loader-agent", description=DESCRIPTION, epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_version(p)
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS if only is None else (only,):
        importlib.import_module(f"agent.cli.{name}").add_parser(sub)
    add_diagnostics(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    command = next((a for a in args if not a.startswith("-")), None)
    only = command if command in SUBCOMMANDS else None   # else the whole line: --help, typos
    return run_command(parse(build_parser(only), argv), logger="agent")


if __name__ == "__main__":
    sys.exit(main())
