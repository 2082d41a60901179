"""``fleet-collector sql``: a read-only query on the fleet database (or through the
running collector that holds it), or on the Parquet lake."""

from __future__ import annotations

import argparse
import csv
import sys
from contextlib import AbstractContextManager
from typing import Any

from collector.cli.common import (
    CERT_HELP,
    SECONDS_MAX,
    bounded,
    format_result,
    json_lines,
    left_out_text,
)
from collector.publish.lake_read import lake_rows
from collector.query.remote import TABLE_ROWS
from collector.query.run import ResultRows, open_rows
from shared.errors import UsageError

SQL_EPILOG = """\
rows: --csv and --json print every row, streamed in bounded memory (also through a
running collector, which sends the result in parts). The table holds at most 10000
rows. With --max-rows N (or the table's cap) the rows after the first N are counted
(for up to half of --timeout; past that "at least") and a note on stderr, and the
table's footer, say how many were left out; the exit status is still 0.

exit status: 0 the rows were printed (all of them, or the first N with the note);
2 bad input, a refused or failed query, or no complete answer from the collector (what
was printed before the error line is incomplete); 3 internal error; 130 interrupted.
"""


def add_parser(sub: Any) -> None:
    q = sub.add_parser("sql", help="run a read-only SQL query on the fleet database",
                       description="Run a read-only query and print the result. Works while "
                                   "`serve` runs on the same file (the query then goes "
                                   "through the collector), or over the Parquet lake "
                                   "(--lake DIR) that one or more collectors export.",
                       epilog=SQL_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    where = q.add_mutually_exclusive_group(required=True)
    where.add_argument("--db", metavar="FILE", help="the fleet database (DuckDB)")
    where.add_argument("--lake", metavar="DIR",
                       help="instead: the Parquet lake the collectors export (serve "
                            "--export DIR, fleet-collector export), every collector's "
                            "part of it, with the same tables and views")
    q.add_argument("query", help='e.g. "SELECT kind, count(*) FROM cycles GROUP BY 1"; - '
                                 'reads it from standard input')
    g = q.add_mutually_exclusive_group()
    g.add_argument("--csv", action="store_true", help="CSV with a header row")
    g.add_argument("--json", action="store_true", help="JSON Lines, one object per row")
    q.add_argument("--max-rows", type=int, metavar="N",
                   help="print at most N rows and say on stderr how many were left out "
                        "(default: all rows for --csv/--json, 10000 for the table)")
    q.add_argument("--customer", metavar="ID",
                   help="tenant mode: see only this customer's rows; no file access, "
                        "queries only, limited to --timeout seconds")
    q.add_argument("--timeout", type=bounded(float, 0, SECONDS_MAX, above=True, what="seconds"),
                   default=30.0,
                   help="seconds for the whole answer through a running collector, and "
                        "in tenant mode (default: 30)")
    q.add_argument("--cert", metavar="PEM", help=CERT_HELP)
    q.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Every row for --csv/--json, written as it arrives; at most --max-rows (the table:
    10000 by default); rows left out are counted and said on stderr, exit 0."""
    fmt = "json" if args.json else "csv" if args.csv else "table"
    cap = args.max_rows if args.max_rows is not None else \
        TABLE_ROWS if fmt == "table" else None
    if cap is not None and cap < 1:
        raise UsageError(f"--max-rows {cap}: give 1 or more (leave it out for all rows)")
    out = sys.stdout
    if args.query == "-":
        if sys.stdin.isatty():
            raise UsageError("sql -: reads the query from standard input, which is a "
                             "terminal (pipe it in: ... | fleet-collector sql --db F -)")
        args.query = sys.stdin.read()
    if args.lake is not None:
        if args.cert:
            raise UsageError("--cert queries a running collector; a lake is read directly "
                             "(--customer for one customer's rows)")
        opened: AbstractContextManager[ResultRows] = lake_rows(args.lake, args.query, cap,
                                                               args.timeout, args.customer)
    else:
        opened = open_rows(args.db, args.query, cap, args.timeout, args.customer,
                           cert=args.cert)
    with opened as rows:
        if fmt == "table":
            res = rows.result()
            print(format_result(res, fmt, rows.left_out, rows.exact))
        elif fmt == "csv":
            w = csv.writer(out, lineterminator="\n")
            w.writerow(rows.columns)
            for part in rows.chunks():
                w.writerows(part)
        else:
            for part in rows.chunks():
                out.write("".join(line + "\n" for line in json_lines(rows.columns, part)))
        out.flush()
    if rows.left_out:
        print(f"note: {rows.shown} rows shown, {left_out_text(rows.left_out, rows.exact)} "
              + (f"(--max-rows {cap})" if args.max_rows is not None else
                 f"(the table shows at most {cap}: raise it with --max-rows N, or give "
                 "--csv or --json for all)"), file=sys.stderr)
    return 0

