"""``loader-agent``: the on-board agent's command line."""

from __future__ import annotations

import sys

from shared.cli import command_line, run_command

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
stays in the spool); 5 `replay`: summaries were quarantined (unreadable, or refused
for good by the collector); 130 interrupted.
"""

#: the subcommands (modules of agent.cli), in the order --help lists them
SUBCOMMANDS = ("identify", "calibrate", "replay", "run", "quarantine", "convert", "simulate",
               "evaluate", "bench")


def main(argv: list[str] | None = None) -> int:
    return run_command(command_line("loader-agent", DESCRIPTION, EPILOG, "agent.cli",
                                    SUBCOMMANDS, argv), logger="agent")


if __name__ == "__main__":
    sys.exit(main())
