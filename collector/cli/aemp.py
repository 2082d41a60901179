"""``fleet-collector aemp``: the ISO 15143-3 (AEMP 2.0) fleet snapshot, as files or over HTTP."""

from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path
from typing import Any

from collector.cli.common import SECONDS_MAX, bounded, office
from collector.publish.aemp import check_base_url, take, write_snapshot
from collector.publish.aemp_http import serve_snapshot
from collector.query.run import complete
from collector.store.fields import check_machine_field
from shared.errors import UsageError


def add_parser(sub: Any) -> None:
    ae = sub.add_parser("aemp", help="ISO 15143-3 (AEMP 2.0) fleet snapshot: files or HTTP",
                        description="Write OUT/Fleet/1.json and 1.xml, 2.json and 2.xml, "
                                    "... (--out), or serve the same pages read-only over "
                                    "HTTP at /Fleet/1, /Fleet/2, ... (--serve, until "
                                    "SIGTERM/SIGINT), XML unless JSON is asked for (Accept: "
                                    "application/json or ?format=json; 406 for a type "
                                    "neither covers): the equipment header from the machine "
                                    "registry (fleet-collector machines --oem/--serial/"
                                    "--pin) and cumulative counters in hours, litres and "
                                    "kilograms, each with its own datetime; snapshotTime "
                                    "is when the snapshot was taken; 100 items per page "
                                    "with absolute self/prev/next/last links.")
    office(ae, customer=False)
    where = ae.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", metavar="DIR", help="write the pages as files")
    where.add_argument("--serve", metavar="HOST:PORT",
                       help="serve them over HTTP, e.g. 127.0.0.1:8015, with the time "
                            "series at /Fleet/Equipment/ID/{id}/{Series}/{start}/{end}/{page} "
                            "(no authentication: loopback, or behind the office's reverse "
                            "proxy)")
    ae.add_argument("--customer", metavar="ID",
                    help="only this customer's machines (through the tenant sandbox)")
    ae.add_argument("--refresh", type=bounded(float, 0, SECONDS_MAX, what="seconds"),
                    default=10.0, metavar="SECONDS",
                    help="with --serve: recompute the snapshot at most this often "
                         "(default: 10)")
    ae.add_argument("--oem", metavar="NAME",
                    help="OEMName for machines whose registry entry has none (default: "
                         "left out for them)")
    ae.add_argument("--base-url", metavar="URL",
                    help="what the pages' links start with, e.g. https://office.example/"
                         "aemp (default: with --serve http://HOST:PORT as served on, so "
                         "0.0.0.0 needs it; "
                         "with --out the folder as a file:// URL)")
    ae.set_defaults(run=run, log_default="INFO")  # a service: a line per meaningful event


def run(args: argparse.Namespace) -> int:
    query = complete(args.db, 1_000_000, args.timeout, args.customer, args.cert)
    try:
        oem = check_machine_field("oem_name", args.oem)
    except ValueError as e:
        raise UsageError(f"--oem: {e}") from None
    try:
        base_url = check_base_url(args.base_url) if args.base_url is not None else None
    except ValueError as e:
        raise UsageError(f"--base-url: {e}") from None
    if args.out:
        try:
            paths = write_snapshot(query, args.out, base_url, oem)
        except ValueError as e:
            raise UsageError(f"{args.db}: {e}") from None
        print(f"wrote {len(paths) // 2} page(s), JSON and XML, under "
              f"{Path(args.out) / 'Fleet'}")
        return 0
    host, _, port = args.serve.rpartition(":")
    if not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise UsageError(f"--serve {args.serve!r}: expected HOST:PORT, e.g. 127.0.0.1:8015")
    try:
        take(query, oem)                   # a bad database or customer fails now, exit 2
    except ValueError as e:
        raise UsageError(f"{args.db}: {e}") from None
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda signum, frame: stop.set())
    try:
        serve_snapshot(query, host.strip("[]"), int(port), stop, args.refresh,
                       base_url=base_url, oem=oem)
    except OSError as e:
        raise UsageError(f"--serve {args.serve}: {e.strerror or e}") from None
    return 0

