"""``fleet-collector serve``: run the collector (Zenoh endpoint + DuckDB)."""

from __future__ import annotations

import argparse
import logging
from typing import Any

from collector.cli.common import SECONDS_MAX, bounded
from collector.ingest.serve import ALL_KEYS, serve
from shared.errors import UsageError
from shared.zconfig import check_endpoint

SERVE_EPILOG = """\
exit status: 0 stopped by SIGTERM/SIGINT after committing and acknowledging what was
queued; 2 cannot start: a malformed --listen/--connect endpoint, a port outside
1-65535, the port already in use or the address not on this host (one "error: ..."
line naming the endpoint, at once); 3 internal error.
"""


def add_parser(sub: Any) -> None:
    s = sub.add_parser("serve", help="run the collector (Zenoh endpoint + DuckDB)",
                       description="Accept Zenoh connections on ENDPOINT and store what "
                                   "agents send in the DuckDB file. SIGTERM/SIGINT stop "
                                   "it cleanly.", epilog=SERVE_EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("--db", required=True, metavar="FILE", help="DuckDB file")
    s.add_argument("-l", "--listen", required=True, action="append", metavar="ENDPOINT",
                   help="e.g. tcp/127.0.0.1:7447 (repeatable)")
    s.add_argument("--subscribe", default=ALL_KEYS, metavar="KEYS",
                   help="the part of the key space this collector owns, e.g. 'fleet/acme/**' "
                        "(default: all of fleet/**)")
    s.add_argument("-e", "--connect", action="append", metavar="ENDPOINT",
                   help="another collector's endpoint to mesh with (repeatable)")
    s.add_argument("--export", metavar="DIR",
                   help="keep this collector's part of the Parquet lake in DIR fresh "
                        "(cycles, operating hours, machines, tickets; see `export`)")
    s.add_argument("--export-every", type=bounded(float, 1, 7 * SECONDS_MAX, what="seconds"),
                   default=300.0, metavar="SECONDS",
                   help="how often to refresh --export (default: 300; also on stop)")
    s.add_argument("--tls-dir", metavar="PKI",
                   help="mutual TLS with the fleet CA in PKI (fleet-collector pki init): "
                        "listen on tls/HOST:PORT; agents need a machine certificate")
    s.add_argument("--tls-key", metavar="FILE",
                   help="with --tls-dir: the collector's private key from FILE instead of "
                        "PKI/collector.key (under systemd, LoadCredential= hands it over "
                        "as %%d/collector.key)")
    s.add_argument("--pki-poll", type=bounded(float, 0.1, SECONDS_MAX, off=0, what="seconds"),
                   default=10.0, metavar="SECONDS",
                   help="with --tls-dir: how often to look for machines issued or revoked "
                        "since; a change reopens the Zenoh session with the new access "
                        "control (default: 10; 0: only at start)")
    s.add_argument("--checkpoint-every", type=bounded(float, 1, SECONDS_MAX, what="seconds"),
                   default=60.0, metavar="SECONDS",
                   help="write DuckDB's WAL into the database file this often, so the WAL "
                        "never holds more than that much data (default: 60)")
    s.add_argument("--sql-workers", type=bounded(int, 1, 64, what="workers"), default=2,
                   metavar="N",
                   help="queries answered at once, each on its own connection (default: "
                        "2); at most 16 more wait, the next is answered 'busy'")
    s.add_argument("--sql-timeout",
                   type=bounded(float, 0, SECONDS_MAX, above=True, what="seconds"),
                   default=600.0, metavar="SECONDS",
                   help="the longest a query may run, whatever its --timeout (default: "
                        "600; a customer's at most 300)")
    s.add_argument("--memory-limit", metavar="SIZE",
                   help="DuckDB's memory limit for the whole collector, e.g. 8GB or 50%% "
                        "(default: DuckDB's, 80%% of RAM); a query that needs more fails, "
                        "the collector goes on")
    s.add_argument("--tenant-memory", type=bounded(float, 0, 2.0**20, above=True, what="MiB"),
                   default=1024.0, metavar="MIB",
                   help="what a customer's query may use beyond the copy of its rows "
                        "(default: 1024 MiB)")
    s.add_argument("-c", "--config", metavar="FILE",
                   help="Zenoh configuration (JSON5, e.g. deploy/zenoh-collector.json5); "
                        "--listen and disabled discovery override it")
    s.set_defaults(run=run, log_default="INFO")   # a service: a line per meaningful event


def run(args: argparse.Namespace) -> int:
    for ep in args.connect or []:
        check_endpoint(ep)
    for ep in args.listen:
        check_endpoint(ep)
        host = ep.split("/", 1)[1].rsplit(":", 1)[0]
        if ep.startswith("tls/") and not args.tls_dir:
            raise UsageError(f"{ep}: a tls/ endpoint needs --tls-dir (see `fleet-collector "
                             "pki init`)")
        if ep.startswith("tcp/") and host not in ("127.0.0.1", "localhost", "[::1]"):
            logging.getLogger("collector").warning(
                "PLAIN TCP on a non-loopback address (%s): anyone on the network can send "
                "and read; use TLS outside the lab", ep)
    return serve(args.db, args.listen, args.subscribe, config_file=args.config,
                 connect=args.connect, export_dir=args.export, export_every=args.export_every,
                 tls_dir=args.tls_dir, pki_poll=args.pki_poll,
                 checkpoint_every=args.checkpoint_every, sql_workers=args.sql_workers,
                 sql_timeout=args.sql_timeout, memory_limit=args.memory_limit,
                 tenant_memory=int(args.tenant_memory * 2**20), tls_key=args.tls_key)
