"""``fleet-collector`` command line (the office side)."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="fleet-collector",
                                description="Fleet collector: stores cycle summaries from "
                                            "loader agents in DuckDB.")
    p.add_subparsers(dest="command", metavar="COMMAND")
    p.parse_args(argv)
    p.print_help()
    return 2


if __name__ == "__main__":
    sys.exit(main())
