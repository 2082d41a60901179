"""``fleet-collector report``: a self-contained HTML usage report of one customer."""

from __future__ import annotations

import argparse
from typing import Any

from collector.cli.common import cert_only, office
from collector.publish.report import build_report
from collector.query.run import complete


def add_parser(sub: Any) -> None:
    rp = sub.add_parser("report", help="write a self-contained HTML usage report",
                        description="Write OUT/report.html for one customer, for its "
                                    "fleet manager: the period covered, a glossary, time "
                                    "share per activity, the machines, loaded distance and "
                                    "bucket load histograms, operators, daily tonnes per "
                                    "hour over each machine's local days, the weighbridge "
                                    "reconciliation where there are tickets, and the "
                                    "configuration recommendations with the figures each "
                                    "rests on.")
    office(rp)
    rp.add_argument("--out", required=True, metavar="DIR")
    rp.add_argument("--catalog", metavar="FILE")
    rp.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    query = complete(args.db, 1_000_000, args.timeout, cert_only(args), args.cert)
    path = build_report(query, args.customer, args.out, args.catalog)
    print(f"wrote {path}")
    return 0

