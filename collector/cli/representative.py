"""``fleet-collector representative``: the most typical cycle of a customer."""

from __future__ import annotations

import argparse
import json
from typing import Any

from collector.cli.common import cert_only, num, office
from collector.query.run import complete
from collector.usage.representative import representative


def add_parser(sub: Any) -> None:
    rv = sub.add_parser("representative", help="the most typical cycle of a customer",
                        description="The medoid cycle on duration, loaded distance and "
                                    "load, for driving-cycle work.")
    office(rv)
    rv.add_argument("--kind", required=True, help="e.g. short_loading")
    rv.add_argument("--json", action="store_true")
    rv.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    query = complete(args.db, 10_000_000, args.timeout, cert_only(args), args.cert)
    r = representative(query, args.customer, args.kind)
    if args.json:
        print(json.dumps(r))
    else:
        load = "-" if r["load"] is None else f"{r['load']:.2f}"
        print(f"most typical {r['kind']} cycle of {r['customer_id']} (medoid of "
              f"{r['candidates']} on {', '.join(r['features'])}): machine {r['machine_id']} "
              f"seq {r['seq']} at {r['started_at']}: {r['duration_s']:.1f} s, r "
              f"{num(r['distance'])} m, load {load} t, events {r['events']}")
    return 0

