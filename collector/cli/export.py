"""``fleet-collector export``: bring the database's part of a Parquet lake up to date."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import duckdb

from collector.publish.lake import export_lake
from collector.store.base import held
from collector.store.db import Store
from shared.errors import UsageError


def add_parser(sub: Any) -> None:
    x = sub.add_parser("export", help="bring the database's part of a Parquet lake up to date",
                       description="Write the tables the views need (cycles, operating, "
                                   "machines, tickets) as hive-partitioned Parquet under "
                                   "OUT: OUT/cycles/customer_id=*/day=*/*.parquet and the "
                                   "like, from a database not in use (a running collector "
                                   "keeps its own part fresh with serve --export). Only "
                                   "partitions that changed since the last export are "
                                   "written; several collectors export into one OUT side "
                                   "by side. Query it with `fleet-collector sql --lake "
                                   "OUT`.")
    x.add_argument("--db", required=True, metavar="FILE",
                   help="the fleet database, not in use by a running collector")
    x.add_argument("--out", required=True, metavar="DIR",
                   help="the lake (created if missing; other collectors' files in it are "
                        "left alone)")
    x.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if not Path(args.db).exists():
        raise UsageError(f"{args.db}: no such database")
    try:
        st = Store(args.db)     # as the collector opens it: an older file gets its lake name
    except duckdb.IOException as e:
        held(e, args.db)
        raise UsageError(f"{args.db}: in use by a running collector; start it with "
                         "--export DIR to keep an export fresh") from None
    try:
        stats = export_lake(st.con, args.out)
    finally:
        st.close()
    print(f"exported to {args.out} as {stats.shard}: {stats.summary()}")
    return 0

