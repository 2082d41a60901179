"""``fleet-collector machines``: the machine registry; a machine's time zone and its
AEMP header fields."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import duckdb

from collector.cli.common import SECONDS_MAX, bounded, format_result
from collector.ingest.admin import field_done
from collector.query.remote import ask_admin
from collector.query.run import run_sql
from collector.store.base import held
from collector.store.db import Store
from collector.store.fields import check_machine_field, check_zone
from shared import wire
from shared.errors import UsageError
from shared.ids import check_id


def add_parser(sub: Any) -> None:
    ms = sub.add_parser("machines", help="list the machine registry; set a machine's time zone "
                                         "or AEMP header fields",
                        description="List the registered machines (from their agents' "
                                    "hellos) with customer, model, max load, time zone, "
                                    "first/last seen and the AEMP header's OEM name, serial "
                                    "number and PIN; or set a machine's time zone with "
                                    "--tz, those header fields with --oem, --serial, --pin "
                                    "(the AEMP feed leaves out what is not set). Days and "
                                    "weeks in the views are the calendar "
                                    "days of the machine's zone (UTC unless set). Works "
                                    "while `serve` runs on the same file (the change then "
                                    "goes through the collector).")
    ms.add_argument("--db", required=True, metavar="FILE")
    ms.add_argument("--tz", nargs=2, metavar=("MACHINE", "ZONE"),
                    help="set MACHINE's time zone to ZONE, an IANA name such as "
                         "Europe/Stockholm or America/Chicago (UTC for UTC)")
    ms.add_argument("--oem", nargs=2, action="append", metavar=("MACHINE", "NAME"),
                    help="set MACHINE's maker, the AEMP feed's OEMName (repeatable; \"\" "
                         "clears it)")
    ms.add_argument("--serial", nargs=2, action="append", metavar=("MACHINE", "SERIAL"),
                    help="set MACHINE's serial number, the AEMP SerialNumber (repeatable; "
                         "\"\" clears it)")
    ms.add_argument("--pin", nargs=2, action="append", metavar=("MACHINE", "PIN"),
                    help="set MACHINE's product identification number (ISO 10261), the "
                         "AEMP PIN (repeatable; \"\" clears it)")
    g = ms.add_mutually_exclusive_group()
    g.add_argument("--csv", action="store_true", help="CSV with a header row")
    g.add_argument("--json", action="store_true", help="JSON Lines, one object per row")
    ms.add_argument("--timeout",
                    type=bounded(float, 0, SECONDS_MAX, above=True, what="seconds"), default=30.0,
                    help="seconds to wait for a running collector")
    ms.set_defaults(run=run)


MACHINE_COLS = ("machine_id", "customer_id", "model", "max_load", "tz", "first_seen",
                "last_seen", "oem_name", "serial_number", "pin")
#: machines' options that set an AEMP header field: (option, registry column)
MACHINE_FIELD_OPTIONS = (("oem", "oem_name"), ("serial", "serial_number"), ("pin", "pin"))


def run(args: argparse.Namespace) -> int:
    """List the machine registry, or set a machine's time zone (--tz MACHINE ZONE) or
    AEMP header fields (--oem, --serial, --pin MACHINE VALUE): directly in the file, or
    through the running collector that holds it."""
    if not Path(args.db).exists():
        raise UsageError(f"{args.db}: no such database")
    changes = _changes(args)
    if changes:
        _apply(args, changes)
        return 0
    return _list(args)


def _changes(args: argparse.Namespace) -> list[tuple[dict[str, Any], str]]:
    """The changes the options ask for, each checked: (admin request, what it does)."""
    changes: list[tuple[dict[str, Any], str]] = []
    if args.tz:
        machine, zone = args.tz
        check_id(machine, "machine id")
        check_zone(zone)
        changes.append(({"op": "set_tz", "machine": machine, "tz": zone},
                        f"machine {machine}: time zone {zone}"))
    for option, field in MACHINE_FIELD_OPTIONS:
        for machine, value in getattr(args, option) or []:
            check_id(machine, "machine id")
            try:
                value = check_machine_field(field, value)
            except ValueError as e:
                raise UsageError(f"--{option} {machine}: {e}") from None
            changes.append(({"op": "set_field", "machine": machine, "field": field,
                             "value": value}, field_done(machine, field, value)))
    return changes


def _apply(args: argparse.Namespace, changes: list[tuple[dict[str, Any], str]]) -> None:
    """Make the changes in the file, or through the running collector holding it."""
    try:
        st = Store(args.db)
    except duckdb.IOException as e:       # held by a running collector: ask it
        held(e, args.db)
        for req, _ in changes:
            print(ask_admin(args.db, req, args.timeout))
        return
    try:
        for req, done in changes:
            if req["op"] == "set_tz":
                st.set_machine_tz(req["machine"], req["tz"])
            else:
                st.set_machine_field(req["machine"], req["field"], req["value"])
            print(done)
    finally:
        st.close()


def _list(args: argparse.Namespace) -> int:
    res = run_sql(args.db, "SELECT * FROM machines ORDER BY machine_id", 1_000_000,
                  args.timeout)
    if res.error:
        raise UsageError(res.error)
    rows = [dict(zip(res.columns, r, strict=True)) for r in res.rows]
    for r in rows:                      # a file from before time zones has no tz: UTC
        r["tz"] = r.get("tz") or "UTC"
    out = wire.SqlResult(wire.SCHEMA_VERSION, list(MACHINE_COLS),
                         ["DOUBLE" if c == "max_load" else "VARCHAR" for c in MACHINE_COLS],
                         [[r.get(c) for c in MACHINE_COLS] for r in rows])
    print(format_result(out, "json" if args.json else "csv" if args.csv else "table"))
    return 0

