"""``fleet-collector``: the office side's command line."""

from __future__ import annotations

import sys

import duckdb

from collector.cli.common import ids_checked, numbers_checked
from shared.cli import command_line, run_command

DESCRIPTION = """\
Fleet collector: receives cycle summaries from loader agents over Zenoh, stores them
exactly once in DuckDB, and answers SQL over the fleet data.

start here:
  fleet-collector serve --db fleet.duckdb --listen tcp/127.0.0.1:7447
  fleet-collector sql --db fleet.duckdb "SELECT kind, count(*) FROM cycles GROUP BY kind"
"""


EPILOG = """\
exit status: 0 success; 1 `pki status`: a certificate expired or expires within
--warn-days; 2 bad input or a setting to fix (one "error: ..." line on stderr: a bad
option, a malformed endpoint or a port outside 1-65535, a listen port already in use,
a collector that cannot be reached, a refused or failed query); 3 internal error
(logged; --debug shows the traceback); 130 interrupted.
"""

#: the subcommands (modules of collector.cli), in the order --help lists them
SUBCOMMANDS = ("serve", "sql", "machines", "pki", "match", "report", "aemp", "representative",
               "fetch-cycle", "export", "bench", "tickets", "web", "watch")


def main(argv: list[str] | None = None) -> int:
    parsed = command_line("fleet-collector", DESCRIPTION, EPILOG, "collector.cli",
                          SUBCOMMANDS, argv)
    parsed.run = numbers_checked(ids_checked(parsed.run))
    return run_command(parsed, (duckdb.Error,), "collector")


if __name__ == "__main__":
    sys.exit(main())
