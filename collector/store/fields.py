"""The registry fields the office sets: a machine's time zone and its AEMP header."""

from __future__ import annotations

import zoneinfo

import duckdb

from shared import duck

__all__ = ["check_zone", "check_machine_field", "MACHINE_FIELDS", "MACHINE_FIELD_LEN"]


def check_zone(name: str) -> str:
    """``name`` if it is an IANA time zone that both Python (zoneinfo) and DuckDB (ICU)
    know; ValueError otherwise (a zone the views cannot read would break them all)."""
    try:
        if name not in zoneinfo.available_timezones():
            raise ValueError
        zoneinfo.ZoneInfo(name)
        with duck.connect() as con:
            con.execute("SELECT timezone(?, TIMESTAMPTZ '2000-01-01 00:00:00+00')",
                        [name]).fetchall()
    except (ValueError, duckdb.Error):
        raise ValueError(f"unknown time zone {name!r} (an IANA name, e.g. Europe/Stockholm "
                         "or America/Chicago)") from None
    return name


#: the registry's fields the office sets for the AEMP header (``machines --oem`` ...)
MACHINE_FIELDS = ("oem_name", "serial_number", "pin")
#: characters at most in one of them
MACHINE_FIELD_LEN = 64


def check_machine_field(field: str, value: str | None) -> str | None:
    """``value`` for the registry field ``field`` (None for "": clear it); ValueError
    naming the field and the rule otherwise."""
    if field not in MACHINE_FIELDS:
        raise ValueError(f"unknown machine field {field!r} (one of {', '.join(MACHINE_FIELDS)})")
    if value is None or value == "":
        return None
    if not isinstance(value, str) or len(value) > MACHINE_FIELD_LEN \
            or not value.isprintable() or value != value.strip():
        raise ValueError(f"{field} {ascii(value)[:80]}: expected printable text of 1 to "
                         f"{MACHINE_FIELD_LEN} characters, no leading or trailing spaces")
    return value
