"""Local days of many cycles at once, with the time-zone rules looked up once per zone and
UTC hour instead of once per cycle (the lake's export: collector/publish/lake.py).

``local_day`` (views.py) takes a zoned machine's cycle through ICU's rules
(``timezone()``), some 45 ns a row: 0.45 s for each pass over 10 M cycles. A zone's
offset from UTC changes only at its transitions, months apart, so over nearly every UTC
hour it is one value; ``zone_hours_sql`` tabulates, for each zone of the registry and
each UTC hour that starts a cycle, the offset at the hour's first and last microsecond,
and keeps it where the two agree (a transition inside the hour, as in zones whose
changes fall on a half hour of UTC, leaves it NULL). ``local_day_by_hour`` then floors
the cycle's local time, its instant plus that offset, to the day, and goes through ICU
where the hour has none: the same day ``local_day`` gives (tests/test_zone_hours.py
compares them over zones with half-hour and 45-minute offsets, 30-minute daylight
saving and changes of rule).
"""

from __future__ import annotations

from collector.usage.views import local_day, utc_offset_us

__all__ = ["zone_hours_sql", "local_day_by_hour", "zone_hour"]

_HOUR_US = 3_600_000_000
_DAY_US = 86_400_000_000


def _floor_div(x: str, d: int) -> str:
    """SQL: x // d floored, in integers (``/`` on a BIGINT is a DOUBLE's, inexact past
    2^53 microseconds, years 1684 and 2255; ``//`` truncates toward zero)."""
    return f"(({x}) - ((({x}) % {d}) + {d}) % {d}) // {d}"


def zone_hour(ts: str) -> str:
    """SQL: the UTC hour of ``ts`` (hours since the epoch), as ``zone_hours_sql``'s table
    keys it."""
    return _floor_div(f"epoch_us({ts})", _HOUR_US)


def zone_hours_sql(name: str) -> str:
    """SQL: a temporary table ``name`` (tz, h, off_us): for each zone of ``machines.tz``
    but UTC and each UTC hour h (hours since the epoch) in which a cycle of a machine in
    that zone starts, the zone's offset in microseconds all through the hour, NULL where
    it changes in it (no more rows than cycles, however many zones and years)."""
    start = "to_timestamp(h * 3600)"
    last = f"({start} + to_microseconds({_HOUR_US - 1}))"
    return f"""
        CREATE OR REPLACE TEMP TABLE {name} AS
        WITH zh AS (SELECT DISTINCT m.tz, {zone_hour('c.started_at')} AS h
                    FROM cycles c JOIN machines m USING (machine_id)
                    WHERE m.tz IS NOT NULL AND m.tz <> 'UTC'),
             o AS (SELECT tz, h,
                          {utc_offset_us(start, 'tz')} AS first_us,
                          {utc_offset_us(last, 'tz')} AS last_us
                   FROM zh)
        SELECT tz, h, CASE WHEN first_us = last_us THEN first_us END AS off_us FROM o"""


def local_day_by_hour(ts: str, tz: str, z: str) -> str:
    """SQL: ``local_day(ts, tz)`` (INTEGER days since 1970-01-01) where ``z`` is the row
    of ``zone_hours_sql``'s table joined on the zone and ``zone_hour(ts)``: the instant
    plus the hour's offset, floored to the day; ``local_day`` where the hour has no
    offset or no row (UTC and NULL have none: their fast path)."""
    return (f"CASE WHEN {z}.off_us IS NULL THEN {local_day(ts, tz)} "
            f"ELSE CAST({_floor_div(f'epoch_us({ts}) + {z}.off_us', _DAY_US)} AS INTEGER) END")
