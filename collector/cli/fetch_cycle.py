"""``fleet-collector fetch-cycle``: a recent cycle's raw signals from its live agent."""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from collector.cli.common import SECONDS_MAX, bounded
from collector.ingest.sidecar import sidecar_path
from collector.query.remote import tls_of
from collector.query.run import run_sql
from shared import duck, wire
from shared.errors import UsageError
from shared.ids import check_id
from shared.zconfig import client_config, open_session


def add_parser(sub: Any) -> None:
    fc = sub.add_parser("fetch-cycle", help="fetch a recent cycle's raw signals from its agent",
                        description="Ask the live agent of MACHINE for the raw samples of "
                                    "cycle SEQ (kept on board for --cycle-ring seconds) and "
                                    "write them as Parquet.")
    fc.add_argument("--machine", required=True, metavar="ID")
    fc.add_argument("--customer", metavar="ID",
                    help="the machine's customer (default: from --db's machine registry; "
                         "needed without --db)")
    fc.add_argument("--seq", required=True, type=int)
    fc.add_argument("--out", required=True, metavar="FILE.parquet")
    fc.add_argument("--db", metavar="FILE", help="a running collector's database (to find "
                                                 "its endpoint)")
    fc.add_argument("-e", "--connect", action="append", metavar="ENDPOINT")
    fc.add_argument("--tls-dir", metavar="PKI",
                    help="with --connect tls/...: the fleet PKI whose collector certificate "
                         "and key (PKI/collector.pem, .key) to present (default: --db's "
                         "running collector's)")
    fc.add_argument("--timeout",
                    type=bounded(float, 0, SECONDS_MAX, above=True, what="seconds"), default=10.0)
    fc.set_defaults(run=run)


def _customer(args: argparse.Namespace, machine: str) -> str:
    """The machine's customer: --customer, or from --db's registry."""
    customer = args.customer
    if customer is None and args.db:
        rows = run_sql(args.db, "SELECT customer_id FROM machines WHERE machine_id = "
                       f"'{machine}'", 1, args.timeout).rows
        if not rows:
            raise UsageError(f"machine {machine} is not in {args.db}'s registry; "
                             "give --customer")
        customer = rows[0][0]
    if customer is None:
        raise UsageError("give --customer ID (or --db of the collector that knows the "
                         "machine)")
    return check_id(customer, "--customer")


def run(args: argparse.Namespace) -> int:
    if not 0 <= args.seq <= wire.SEQ_MAX:
        raise UsageError(f"--seq must be a cycle's number, 0 to {wire.SEQ_MAX}, got {args.seq}")
    if not 0 < args.timeout <= 3600:        # NaN too
        raise UsageError(f"--timeout must be a number of seconds above 0 and at most 3600, "
                         f"got {args.timeout}")
    eps = args.connect
    info = {"tls_dir": args.tls_dir} if args.tls_dir else {}
    if not eps:
        try:
            info = json.loads(sidecar_path(args.db).read_text())
        except (OSError, ValueError, TypeError):
            raise UsageError("give --connect ENDPOINT, or --db of a running collector") from None
        eps = [e.replace("0.0.0.0", "127.0.0.1") for e in info.get("listen", [])]
        if args.tls_dir:
            info["tls_dir"] = args.tls_dir
    if any(e.startswith("tls/") for e in eps) and not info.get("tls_dir"):
        raise UsageError(f"{', '.join(eps)}: a tls/ endpoint needs --tls-dir PKI (the "
                         "collector's certificate), or --db of the running collector")
    machine = check_id(args.machine, "--machine")
    # the machine's own key: an agent answers on no key expression (docs/wire.md)
    key = wire.keys.cycle(_customer(args, machine), machine)
    with open_session(client_config(eps, tls_of(info)),
                      f"cannot reach {', '.join(eps)}") as s:
        reply: wire.Message | None = None
        for r in s.get(key, payload=wire.encode(wire.CycleRequest(wire.SCHEMA_VERSION,
                                                                  args.seq)),
                       timeout=args.timeout):
            if r.ok is not None:
                reply = wire.decode(r.ok.payload.to_bytes())
    if reply is None:
        raise UsageError(f"machine {args.machine} did not answer (is its agent running?)")
    if isinstance(reply, wire.Nack):
        raise UsageError(f"machine {args.machine}: {reply.reason}")
    if not isinstance(reply, wire.CycleSignals):
        raise UsageError(f"machine {args.machine} answered with a {type(reply).__name__} "
                         "message, not the cycle's signals")
    cols = {c: np.asarray(v) for c, v in zip(reply.columns, reply.values, strict=True)}
    con = duck.connect()
    con.register("sig", cols)
    out = str(args.out).replace("'", "''")
    con.execute(f"COPY (SELECT * FROM sig) TO '{out}' (FORMAT parquet)").fetchall()
    con.close()
    print(f"wrote {args.out}: cycle {reply.seq} of {args.machine}, "
          f"{len(reply.values[0])} samples, {reply.end - reply.start:.1f} s")
    return 0

