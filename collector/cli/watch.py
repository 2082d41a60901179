"""``fleet-collector watch``: the machines' live status as it arrives
(collector/live/watch.py)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import Any

from collector.cli.common import SECONDS_MAX, bounded
from collector.live.watch import watch

WATCH_EPILOG = """\
a line per status: its time (UTC), customer/machine, the cycle kinds in progress with
how far each is (idle: none), the last event and how long ago it was, and since when
the cycle in progress runs; a line when a machine comes online or goes offline (those
online when the watch starts first). --json: the same as JSON Lines, "type" "status"
or "presence".

exit status: 0 stopped by --count, --duration, SIGINT or SIGTERM; 2 no running
collector holds the database, or it cannot be reached; 3 internal error.
"""


def add_parser(sub: Any) -> None:
    w = sub.add_parser("watch", help="print the machines' live status as it arrives",
                       description="Print each machine's live status as it arrives (as "
                                   "candump shows a bus), through the running collector "
                                   "that holds the database.",
                       epilog=WATCH_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    w.add_argument("--db", required=True, metavar="FILE",
                   help="the fleet database a running collector holds (its endpoints and "
                        "TLS are read from FILE.collector.json)")
    w.add_argument("--customer", metavar="ID", help="only this customer's machines")
    w.add_argument("--json", action="store_true", help="JSON Lines, one object per line")
    w.add_argument("--count", type=bounded(int, 1, 2**62, what="a number of statuses"),
                   metavar="N", help="stop after N statuses")
    w.add_argument("--duration", type=bounded(float, 0, SECONDS_MAX, above=True,
                                              what="seconds"), metavar="SECONDS",
                   help="stop after this long")
    w.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda signum, frame: stop.set())
    watch(args.db, args.customer, sys.stdout, sys.stderr, not args.json, args.count,
          args.duration, stop)
    return 0
