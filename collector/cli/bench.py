"""``fleet-collector bench``: ingest throughput, or (--flood, --profiles, --export,
--lake) the other benchmarks of collector/bench/."""

from __future__ import annotations

import argparse
import json
from typing import Any

from collector.bench.flood import flood_bench, print_flood
from collector.bench.ingest import ingest_bench
from collector.bench.views import (
    export_bench,
    lake_bench,
    print_export,
    print_lake,
    print_profiles,
    profile_bench,
    set_limits,
)
from collector.cli.common import bounded

#: the --help text: the ingest benchmark's own description (collector/bench/ingest.py)
DESCRIPTION = """\
``fleet-collector bench``: ingest throughput from many concurrent agents, over loopback.

Starts a real collector on a fresh DuckDB file, then N agent sessions (spread over a
few processes, one thread each) that send batches of synthetic summaries and wait
for each acknowledgement, as agents do. Reports acknowledged summaries per second and
checks the database afterwards: every summary must be there exactly once.
"""


def add_parser(sub: Any) -> None:
    b = sub.add_parser("bench", help="ingest throughput from many concurrent agents",
                       description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(b)
    b.set_defaults(run=run)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--agents", type=bounded(int, 1, 10_000, what="agents"), default=50)
    ap.add_argument("--per-agent", type=bounded(int, 1, 10_000_000, what="summaries"),
                    default=4000, help="summaries per agent")
    ap.add_argument("--batch", type=bounded(int, 1, 10_000, what="summaries"),
                    default=500)
    ap.add_argument("--procs", type=bounded(int, 1, 64, what="processes"), default=5,
                    help="sender processes")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--flood", action="store_true",
                    help="instead: one machine's ack latency, quiet and while another "
                         "floods the collector (collector/bench/flood.py)")
    ap.add_argument("--profiles", type=bounded(int, 0, 100_000_000, what="cycles"), default=0,
                    metavar="N",
                   help="instead: time the profile and matching views over N synthetic "
                        "cycles (1000 machines, 50 customers)")
    ap.add_argument("--export", type=bounded(int, 0, 100_000_000, what="cycles"), default=0,
                    metavar="N",
                    help="instead: time the lake export of a database of N synthetic cycles "
                         "(first, again unchanged, after one more hour of cycles)")
    ap.add_argument("--lake", type=bounded(int, 0, 100_000_000, what="cycles"), default=0,
                    metavar="N",
                    help="instead: export N synthetic cycles (generated, no database file) "
                         "into a lake and time the profile views over it")
    ap.add_argument("--dir", metavar="DIR",
                    help="with --export/--lake: work in DIR (default: a temporary "
                         "directory; removed afterwards, unless --keep)")
    ap.add_argument("--keep", action="store_true",
                    help="with --lake and --dir: keep the lake in DIR/lake-N, and time a "
                         "lake already there as it is instead of generating it again")
    ap.add_argument("--memory-limit", metavar="SIZE",
                    help="with --profiles/--export/--lake: DuckDB's memory_limit on every "
                         "connection (e.g. 8GB; the lake then opened unconfined)")
    ap.add_argument("--temp-dir", metavar="DIR",
                    help="with --profiles/--export/--lake: DuckDB's temp_directory, where "
                         "it spills (alone or with --memory-limit; the lake then opened "
                         "unconfined)")



def run(args: argparse.Namespace) -> int:
    set_limits(args.memory_limit, args.temp_dir)
    if args.export or args.lake:
        res = export_bench(args.export, args.dir) if args.export else \
            lake_bench(args.lake, args.dir, args.keep)
        if args.json:
            print(json.dumps(res, indent=2))
        elif args.export:
            print_export(res)
        else:
            print_lake(res)
        return 0
    if args.flood:
        res = flood_bench()
        print(json.dumps(res, indent=2)) if args.json else print_flood(res)
        return 0 if res["stored"] == res["expected"] else 1
    if args.profiles:
        res = profile_bench(args.profiles)
        if args.json:
            print(json.dumps(res, indent=2))
        else:
            print_profiles(res)
        return 0
    return ingest_bench(args)
