"""``fleet-collector tickets import``: weighbridge tickets in, for reconciliation
(collector/usage/tickets.py)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import duckdb

from collector.cli.common import SECONDS_MAX, bounded
from collector.ingest.admin import MAX_TICKETS
from collector.query.remote import ask_admin
from collector.store.base import held
from collector.store.db import Store
from collector.usage.tickets import (
    BAND,
    MAX_LAG,
    MIN_LAG,
    MIN_TRUCKS,
    TIE,
    BadRow,
    Ticket,
    import_rows,
    read_tickets,
)
from shared.errors import UsageError

IMPORT_HELP = f"""\
Import weighbridge tickets for reconciliation of the load estimate. FILE.csv has a
header row naming its columns (any order, any case):

  ticket_id   the scale's ticket number (1-64 printable characters)
  customer    the customer id the load was for
  weighed_at  ISO 8601 time, with a UTC offset (2026-12-14T08:12:31+01:00 or ...Z);
              without one it is read in --tz ZONE
  net_t       net weight in tonnes, a decimal with '.' (a file split by ';' may use
              decimal commas)
  hauler      optional: the truck or hauling company
  machine     optional: the loader that loaded it, where the scale records it

Each ticket is matched to the truck load (truck_loads) of its customer (and machine,
if named) whose last bucket ended closest before weighed_at, between --min-lag and
--max-lag seconds before (a truck two tickets claim goes to the first weighed; a
ticket whose two latest trucks ended less than {TIE:g} s apart is ambiguous). A machine
whose ratio ticket/estimate differs from 1 by more than {100 * BAND:g}% over at least
{MIN_TRUCKS} matched trucks is flagged for recalibration (fleet-collector match says so;
the report plots the ratio). See the views ticket_matches, machine_reconciliation,
machine_drift, unmatched_tickets and unmatched_trucks (docs/reconciliation.md).

example:
  fleet-collector tickets import --db fleet.duckdb --min-lag 120 scale-2026-12-14.csv
"""

IMPORT_EPILOG = """\
Tickets are identified by customer and ticket id: importing a file again adds nothing,
and a stored ticket is never changed (a row giving its id other content is a bad row).
Works while `serve` runs on the same file (the tickets then go through the collector).

exit status: 0 imported (with --skip-bad, bad rows are listed on stderr); 2 bad input:
one "error: FILE:LINE: column C: ..." line per bad row (at most 20, then a count) and
nothing stored, an unreadable file or header, or a collector that cannot be reached;
3 internal error.
"""

#: bad rows listed one a line, then counted
SHOW_BAD = 20


def add_parser(sub: Any) -> None:
    tk = sub.add_parser("tickets", help="weighbridge tickets: import for reconciliation",
                        description=IMPORT_HELP,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    tks = tk.add_subparsers(dest="tickets_command", required=True, metavar="ACTION")
    im = tks.add_parser("import", help="import a weighbridge CSV file",
                        description=IMPORT_HELP, epilog=IMPORT_EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    im.add_argument("file", metavar="FILE.csv", help="the weighbridge's tickets")
    im.add_argument("--db", required=True, metavar="FILE", help="fleet database (DuckDB)")
    im.add_argument("--tz", metavar="ZONE",
                    help="IANA zone of times without a UTC offset (e.g. Europe/Stockholm); "
                         "without it such a time is a bad row")
    im.add_argument("--min-lag", type=float, default=MIN_LAG, metavar="SECONDS",
                    help="the shortest time from a truck's last bucket to its weighing: "
                         f"the drive to the scale (default: {MIN_LAG:g})")
    im.add_argument("--max-lag", type=float, default=MAX_LAG, metavar="SECONDS",
                    help=f"the longest such time (default: {MAX_LAG:g})")
    im.add_argument("--skip-bad", action="store_true",
                    help="store the good rows and list the bad ones (default: a file with "
                         "a bad row stores nothing)")
    im.add_argument("--timeout",
                    type=bounded(float, 0, SECONDS_MAX, above=True, what="seconds"), default=30.0,
                    help="seconds to wait for a running collector")
    tk.set_defaults(run=run)
    im.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "tickets_command", None) != "import":
        raise UsageError("fleet-collector tickets import FILE.csv --db FILE")
    if not Path(args.db).exists():
        raise UsageError(f"{args.db}: no such database")
    try:
        tickets, bad = read_tickets(args.file, args.tz, args.min_lag, args.max_lag)
    except FileNotFoundError:
        raise UsageError(f"{args.file}: no such file") from None
    name = str(args.file)
    if bad:
        _bad_rows(name, bad, args.skip_bad)
    res = _store(args, name, tickets, atomic=not args.skip_bad)
    line_of = {t.ticket_id: t.line for t in tickets}
    if res["conflicts"]:
        for tid in res["conflicts"][:SHOW_BAD]:
            print(f"{'refused' if args.skip_bad else 'error'}: {name}:{line_of.get(tid, '?')}:"
                  f" column ticket_id: ticket {tid} is stored with other content (a stored "
                  "ticket is never changed)", file=sys.stderr)
        if not args.skip_bad:
            raise UsageError(f"{name}: {len(res['conflicts'])} ticket(s) already stored with "
                             "other content (listed above); nothing stored")
    print(f"{name}: {res['stored']} tickets stored, {res['duplicates']} already held"
          + (f", {len(bad) + len(res['conflicts'])} refused" if args.skip_bad else ""))
    for c in res.get("unknown_customers", []):
        print(f"note: customer {c} has no machine in the registry yet: its tickets match "
              "once its machines deliver", file=sys.stderr)
    return 0


def _bad_rows(name: str, bad: list[BadRow], skip_bad: bool) -> None:
    """List the bad rows on stderr; without --skip-bad, refuse the file."""
    for b in bad[:SHOW_BAD]:
        print(f"{'refused' if skip_bad else 'error'}: {b.text(name)}", file=sys.stderr)
    if len(bad) > SHOW_BAD:
        print(f"... and {len(bad) - SHOW_BAD} more bad rows", file=sys.stderr)
    if not skip_bad:
        raise UsageError(f"{name}: {len(bad)} bad row{'s' if len(bad) != 1 else ''} "
                         "(listed above); nothing stored")


def _store(args: argparse.Namespace, name: str, tickets: list[Ticket],
           atomic: bool) -> dict[str, Any]:
    """Store the tickets in the file, or through the running collector that holds it."""
    try:
        st = Store(args.db)
    except duckdb.IOException as e:         # held by a running collector: ask it
        held(e, args.db)
        st = None
    if st is not None:
        try:
            return import_rows(st.con, tickets, time.time(), atomic)
        finally:
            st.close()
    if len(tickets) > MAX_TICKETS:
        raise UsageError(f"{name}: {len(tickets)} tickets; through a running collector "
                         f"at most {MAX_TICKETS} go in one import (one transaction): "
                         "split the file, or import while no collector holds the "
                         "database")
    res = ask_admin(args.db, {"op": "import_tickets", "atomic": atomic,
                              "rows": [t.row() for t in tickets]}, args.timeout)
    if not isinstance(res, dict):
        raise UsageError(f"{args.db}: the running collector does not import tickets "
                         f"(an older release?): {res}")
    return res
