"""``fleet-collector sql``: read-only queries on the fleet database (or through the
running collector that holds it), or on the Parquet lake: one, a script, or the
interactive shell (collector/cli/sql_shell.py), printed in a mode of
collector/cli/sql_output.py."""

from __future__ import annotations

import argparse
import shutil
import sys
from contextlib import AbstractContextManager
from typing import Any

from collector.cli.common import CERT_HELP, SECONDS_MAX, bounded
from collector.cli.sql_output import MODES
from collector.cli.sql_shell import SCRIPT_MAX, Session, run_script, shell
from collector.publish.lake_read import lake_rows
from collector.query.run import open_rows
from shared.errors import UsageError

SQL_EPILOG = """\
statements: QUERY may hold several statements, each a read-only query, run in order;
a line starting with '.' is a dot command (.tables, .schema [NAME], .mode MODE,
.maxrows N, .help). With no QUERY and no -c, the statements come from standard input,
or, on a terminal, from an interactive shell (Ctrl-D leaves it).

rows: --csv, --json and --line print every row, streamed in bounded memory (also
through a running collector, which sends the result in parts). The table and
--markdown hold at most 10000 rows; on a terminal the table is fitted to its width
(the widest cells cut with '...', columns that do not fit left out and said in the
footer). With --max-rows N (or the table's cap) the rows after the first N are counted
(for up to half of --timeout; past that "at least") and a note on stderr, and the
table's footer, say how many were left out; the exit status is still 0.

exit status: 0 the rows were printed (all of them, or the first N with the note);
2 bad input, a refused or failed query, or no complete answer from the collector (what
was printed before the error line is incomplete; in a script, the statements before
the failing one were printed); 3 internal error; 130 interrupted.
"""


def add_parser(sub: Any) -> None:
    q = sub.add_parser("sql", help="run read-only SQL queries on the fleet database",
                       description="Run read-only queries and print the results, or open "
                                   "an interactive shell. Works while `serve` runs on the "
                                   "same file (the queries then go through the "
                                   "collector), or over the Parquet lake (--lake DIR) "
                                   "that one or more collectors export.",
                       epilog=SQL_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    where = q.add_mutually_exclusive_group(required=True)
    where.add_argument("--db", metavar="FILE", help="the fleet database (DuckDB)")
    where.add_argument("--lake", metavar="DIR",
                       help="instead: the Parquet lake the collectors export (serve "
                            "--export DIR, fleet-collector export), every collector's "
                            "part of it, with the same tables and views")
    q.add_argument("query", nargs="?",
                   help='e.g. "SELECT kind, count(*) FROM cycles GROUP BY 1"; several '
                        "statements run in order; - reads them from standard input; "
                        "none: standard input, or the shell on a terminal")
    q.add_argument("-c", "--command", metavar="SQL", dest="statements",
                   help="the statements to run (as QUERY), e.g. -c .tables")
    g = q.add_mutually_exclusive_group()
    g.add_argument("--csv", action="store_true", help="CSV with a header row")
    g.add_argument("--json", action="store_true", help="JSON Lines, one object per row")
    g.add_argument("--line", action="store_true", help="one 'column = value' line per cell")
    g.add_argument("--markdown", action="store_true", help="a Markdown table")
    g.add_argument("--mode", choices=MODES, help="the output mode by name (as .mode)")
    q.add_argument("--max-rows", type=int, metavar="N",
                   help="print at most N rows and say on stderr how many were left out "
                        "(default: all rows for --csv/--json/--line, 10000 for the table)")
    q.add_argument("--customer", metavar="ID",
                   help="tenant mode: see only this customer's rows; no file access, "
                        "queries only, limited to --timeout seconds")
    q.add_argument("--timeout", type=bounded(float, 0, SECONDS_MAX, above=True, what="seconds"),
                   default=30.0,
                   help="seconds for the whole answer through a running collector, and "
                        "in tenant mode (default: 30)")
    q.add_argument("--cert", metavar="PEM", help=CERT_HELP)
    q.set_defaults(run=run)


def _mode(args: argparse.Namespace) -> str:
    for m in ("csv", "json", "line", "markdown"):
        if getattr(args, m):
            return m
    return args.mode or "table"


def _stdin_script() -> str:
    text = sys.stdin.read(SCRIPT_MAX + 1)
    if len(text) > SCRIPT_MAX:
        raise UsageError(f"standard input: a script of more than {SCRIPT_MAX >> 20} MiB")
    return text


def run(args: argparse.Namespace) -> int:
    """Every row for --csv/--json/--line, written as it arrives; at most --max-rows (the
    table: 10000 by default); rows left out are counted and said on stderr, exit 0."""
    if args.max_rows is not None and args.max_rows < 1:
        raise UsageError(f"--max-rows {args.max_rows}: give 1 or more (leave it out for "
                         "all rows)")
    if args.query is not None and args.statements is not None:
        raise UsageError("give the statements once: as QUERY or with -c, not both")
    if args.lake is not None and args.cert:
        raise UsageError("--cert queries a running collector; a lake is read directly "
                         "(--customer for one customer's rows)")

    def opener(sql: str, cap: int | None) -> AbstractContextManager[Any]:
        if args.lake is not None:
            return lake_rows(args.lake, sql, cap, args.timeout, args.customer)
        return open_rows(args.db, sql, cap, args.timeout, args.customer, cert=args.cert)
    out = sys.stdout
    width = shutil.get_terminal_size().columns if out.isatty() else None
    session = Session(opener, _mode(args), args.max_rows, out, sys.stderr, width)
    text = args.statements if args.statements is not None else args.query
    if text is None and sys.stdin.isatty():
        return shell(session, args.lake or args.db)
    if text is None or text == "-":
        if sys.stdin.isatty():
            raise UsageError("sql -: reads the statements from standard input, which is a "
                             "terminal (pipe them in, or leave - out for the shell)")
        text = _stdin_script()
    if not text.strip():
        raise UsageError("no statement to run")
    run_script(session, text)
    return 0
