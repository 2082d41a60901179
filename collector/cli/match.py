"""``fleet-collector match``: configuration options ranked for a customer's machines."""

from __future__ import annotations

import argparse
import json
from typing import Any

from collector.cli.common import cert_only, num, office, pct
from collector.query.run import complete
from collector.usage.match import load_catalog, match
from collector.usage.tickets import recalibration, recalibration_text
from shared.errors import UsageError


def add_parser(sub: Any) -> None:
    mt = sub.add_parser("match", help="rank configuration options for a customer's machines",
                        description="Rank the catalog's configuration options for each "
                                    "machine of a customer, with the usage figures that "
                                    "drove each recommendation (the recommendations view "
                                    "holds the same).")
    office(mt, timeout=30.0)
    mt.add_argument("--catalog", metavar="FILE", help="options catalog TOML "
                                                     "(default: the built-in one)")
    mt.add_argument("--json", action="store_true", help="JSON Lines, one recommendation each")
    mt.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    figs, out = match(complete(args.db, 100000, args.timeout, cert_only(args), args.cert),
                      load_catalog(args.catalog), args.customer)
    if not figs:
        raise UsageError(f"no cycles of customer {args.customer!r} in {args.db}")
    if args.json:
        for r in out:
            print(json.dumps({"customer_id": r.customer_id, "machine_id": r.machine_id,
                              "option_id": r.option.id, "option": r.option.name,
                              "weight": r.option.weight, "because": r.explanation()}))
        return 0
    try:
        drift = recalibration(complete(args.db, 100000, args.timeout), args.customer)
    except ValueError:             # a collector of an older release: no such view
        drift = {}
    for m in figs:
        mine = [r for r in out if r.machine_id == m]
        f = figs[m]
        print(f"{m}: {pct(f['short_share'])} short, {pct(f['long_share'])} long loading, "
              f"{pct(f['idle_share'])} idle, {num(f['loads_per_h'])} loads/h, "
              f"mean fill {pct(f['fill_mean'])}")
        if m in drift:             # the figures above rest on the load estimate
            print(f"  {recalibration_text(drift[m])}")
        if not mine:
            print("  no option of the catalog stands out for this usage")
        for i, r in enumerate(mine, 1):
            print(f"  {i}. {r.explanation()}")
    return 0

