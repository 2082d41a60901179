"""``fleet-collector web``: the tables and views in a browser, read-only
(collector/publish/web.py)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from typing import Any

from collector.cli.common import CERT_HELP, SECONDS_MAX, bounded
from collector.publish.web import PAGE_ROWS, RESULT_ROWS, Source, serve_web
from shared.errors import UsageError

#: where the pages are served unless --listen says otherwise
DEFAULT_LISTEN = "127.0.0.1:8016"

WEB_EPILOG = f"""\
pages: / lists the tables and views with their row counts and columns; /table/NAME and
/view/NAME show {PAGE_ROWS} rows a page (?page=K); /query?sql=... runs a query and shows
its first {RESULT_ROWS} rows, /query.csv and /query.json give every row as a download.
Every query runs as `fleet-collector sql` runs it: read-only, one statement, a tenant's
rows only with --customer or --cert, through the running collector that holds the file.

There is no authentication: keep the default loopback address, or put it behind the
office's reverse proxy. Runs until SIGTERM/SIGINT (exit 0); exit 2 when the database,
the lake or the customer cannot be queried, or the address cannot be listened on.
"""


def add_parser(sub: Any) -> None:
    w = sub.add_parser("web", help="browse and query the tables and views read-only in "
                                   "a web browser",
                       description="Serve the tables and views as read-only web pages: "
                                   "an index with row counts and columns, a page per "
                                   "table and view, and a query box with CSV and JSON "
                                   "downloads. Prints the address, then serves until "
                                   "SIGTERM/SIGINT.",
                       epilog=WEB_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    where = w.add_mutually_exclusive_group(required=True)
    where.add_argument("--db", metavar="FILE", help="the fleet database (DuckDB), or the "
                                                    "running collector that holds it")
    where.add_argument("--lake", metavar="DIR", help="instead: the Parquet lake the "
                                                      "collectors export")
    w.add_argument("--listen", metavar="HOST:PORT", default=DEFAULT_LISTEN,
                   help=f"where to serve (default: {DEFAULT_LISTEN}; port 0: any free "
                        "one, printed)")
    w.add_argument("--customer", metavar="ID",
                   help="tenant mode: only this customer's rows, as `sql --customer`")
    w.add_argument("--cert", metavar="PEM", help=CERT_HELP)
    w.add_argument("--timeout", type=bounded(float, 0, SECONDS_MAX, above=True,
                                             what="seconds"), default=30.0,
                   help="seconds for each query's answer, as `sql --timeout` (default: "
                        "30); a connection lasts at most 10 s more")
    w.set_defaults(run=run, log_default="INFO")  # a service: a line per request


def listen_address(text: str) -> tuple[str, int]:
    """HOST:PORT ([HOST]:PORT for IPv6) as (host, port); UsageError naming --listen."""
    host, _, port = text.rpartition(":")
    host = host.strip("[]")
    if not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise UsageError(f"--listen {text!r}: expected HOST:PORT with a port from 0 to "
                         f"65535, e.g. {DEFAULT_LISTEN}")
    return host, int(port)


def run(args: argparse.Namespace) -> int:
    if args.lake is not None and args.cert:
        raise UsageError("--cert queries a running collector; a lake is read directly "
                         "(--customer for one customer's rows)")
    host, port = listen_address(args.listen)
    src = Source(args.db, args.lake, args.customer, args.cert, args.timeout)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda signum, frame: stop.set())

    def ready(url: str) -> None:
        print(f"serving {src.where()} read-only at {url}", flush=True)
    try:
        serve_web(src, host, port, stop, ready)
    except OSError as e:
        if e.filename is not None:       # (a file the query opened, not the socket)
            raise
        raise UsageError(f"--listen {args.listen}: {e.strerror or e}") from None
    sys.stdout.flush()
    return 0
