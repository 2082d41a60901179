"""The SQL semantics the views rely on, pinned to today's exact values (DuckDB 2.0.1).

DuckDB has changed arithmetic under unchanged SQL before (``//`` on a DOUBLE, CAST
rounding). Each case here asserts one fact the views, the store or the export build on;
after an upgrade a failure names what changed and what depends on it, so it is fixed
in the views (and re-pinned here) before it reaches a fleet database.
"""

from __future__ import annotations

import datetime as dt

import duckdb
import pytest

T = dt.datetime
D = dt.date

# (what, SQL of one value, the value today, what depends on it)
CASES = [
    # -- integer division and `//` ------------------------------------------------------
    ("integer // integer truncates", "SELECT 7 // 2", 3,
     "nothing any more (the views floor explicitly); kept to see it move"),
    ("integer // truncates toward zero, not down", "SELECT -7 // 2", -3,
     "nothing any more (the views floor explicitly); kept to see it move"),
    ("// on a DOUBLE is plain division", "SELECT 7.9 // 2", 3.95,
     "the day math: views._local_day must use floor(), never //"),
    ("// on a DOUBLE returns DOUBLE", "SELECT typeof(7.0::DOUBLE // 2)", "DOUBLE",
     "the day math: views._local_day must use floor(), never //"),
    # -- CAST rounding -------------------------------------------------------------------
    ("CAST(DECIMAL AS INTEGER) rounds", "SELECT CAST(20801.54 AS INTEGER)", 20802,
     "every day number: views._local_day floors before it casts"),
    ("CAST(DECIMAL AS INTEGER) rounds half away from zero",
     "SELECT CAST(-0.5 AS INTEGER)", -1, "views._local_day (floor, then CAST)"),
    ("CAST(DOUBLE AS INTEGER) rounds", "SELECT CAST(20801.54::DOUBLE AS INTEGER)", 20802,
     "views._local_day: CAST(floor(epoch(ts) / 86400) AS INTEGER) for UTC machines"),
    ("CAST(DOUBLE AS INTEGER) rounds half to even", "SELECT CAST(2.5::DOUBLE AS INTEGER)", 2,
     "views._local_day (floor, then CAST)"),
    # -- epoch(), to_timestamp(), floor of an epoch to a day ------------------------------
    ("epoch(TIMESTAMPTZ) is DOUBLE seconds",
     "SELECT epoch(TIMESTAMPTZ '2026-03-02 23:40:00.25+00')", 1772494800.25,
     "machine_day (durations, spans, days), cycle_facts.duration_s, truck_loads"),
    ("epoch() returns DOUBLE", "SELECT typeof(epoch(TIMESTAMPTZ '2026-03-02 23:40:00+00'))",
     "DOUBLE", "views._local_day (floor of a DOUBLE)"),
    ("to_timestamp(DOUBLE) is TIMESTAMPTZ", "SELECT typeof(to_timestamp(1772494800.25))",
     "TIMESTAMP WITH TIME ZONE", "Store.insert_cycles / upsert_operating (started_at, hour)"),
    ("to_timestamp keeps the fraction",
     "SELECT epoch(to_timestamp(1772494800.25))", 1772494800.25,
     "Store.insert_cycles: cycle times to the sample"),
    ("to_timestamp(0) is the epoch in UTC",
     "SELECT strftime(timezone('UTC', to_timestamp(0)), '%Y-%m-%d %H:%M:%S')",
     "1970-01-01 00:00:00", "Store.insert_cycles"),
    ("floor(DOUBLE) returns DOUBLE", "SELECT typeof(floor(1.5::DOUBLE))", "DOUBLE",
     "views._local_day"),
    ("floor of epoch: 23:59:59 UTC is that day",
     "SELECT CAST(floor(epoch(TIMESTAMPTZ '2026-03-02 23:59:59+00') / 86400) AS INTEGER)",
     20514, "machine_day.day / cycle_facts.day of UTC machines"),
    ("floor of epoch: 12:00 UTC is that day",
     "SELECT CAST(floor(epoch(TIMESTAMPTZ '2026-03-02 12:00:00+00') / 86400) AS INTEGER)",
     20514, "machine_day.day / cycle_facts.day of UTC machines"),
    # -- date arithmetic -----------------------------------------------------------------
    ("DATE + INTEGER is a DATE", "SELECT DATE '1970-01-01' + 20514", D(2026, 3, 2),
     "machine_day.day, cycle_facts.day (DATE '1970-01-01' + d)"),
    ("DATE - DATE is BIGINT days", "SELECT DATE '2026-03-02' - DATE '1970-01-01'", 20514,
     "views._local_day of zoned machines"),
    ("DATE - DATE type", "SELECT typeof(DATE '2026-03-02' - DATE '1970-01-01')", "BIGINT",
     "views._local_day casts it to INTEGER (DATE + BIGINT does not bind)"),
    ("date_trunc('week') of a Sunday is its Monday",
     "SELECT CAST(date_trunc('week', DATE '2026-03-08') AS DATE)", D(2026, 3, 2),
     "machine_day.week, cycle_facts.week, machine_week (ISO weeks, Monday first)"),
    ("date_trunc('week') of a Monday is itself",
     "SELECT CAST(date_trunc('week', DATE '2026-03-09') AS DATE)", D(2026, 3, 9),
     "machine_day.week, cycle_facts.week, machine_week"),
    ("date_trunc('week', DATE) returns TIMESTAMP",
     "SELECT typeof(date_trunc('week', DATE '2026-03-09'))", "TIMESTAMP",
     "the views CAST it to DATE"),
    # -- time zones: IANA names, DST -----------------------------------------------------
    ("timezone(IANA, TIMESTAMPTZ) is local wall time",
     "SELECT timezone('Europe/Stockholm', TIMESTAMPTZ '2026-03-02 23:40:00+00')",
     T(2026, 3, 3, 0, 40), "machine_day.day / cycle_facts.day of zoned machines"),
    ("timezone() returns TIMESTAMP",
     "SELECT typeof(timezone('Europe/Stockholm', TIMESTAMPTZ '2026-03-02 23:40:00+00'))",
     "TIMESTAMP", "views._local_day (CAST to DATE)"),
    ("AT TIME ZONE equals timezone()",
     "SELECT TIMESTAMPTZ '2026-03-02 23:40:00+00' AT TIME ZONE 'Europe/Stockholm'",
     T(2026, 3, 3, 0, 40), "views._local_day (either spelling)"),
    ("local day of a timestamp", "SELECT CAST(timezone('Europe/Stockholm', "
     "TIMESTAMPTZ '2026-03-02 23:40:00+00') AS DATE)", D(2026, 3, 3),
     "machine_day.day of zoned machines"),
    ("a negative offset", "SELECT timezone('America/Chicago', "
     "TIMESTAMPTZ '2026-03-02 05:59:00+00')", T(2026, 3, 1, 23, 59),
     "machine_day.day of machines west of Greenwich"),
    ("DST starts: 00:59:59 UTC is 01:59:59 CET", "SELECT timezone('Europe/Stockholm', "
     "TIMESTAMPTZ '2026-03-29 00:59:59+00')", T(2026, 3, 29, 1, 59, 59),
     "operating hours of the day clocks go forward (23 h)"),
    ("DST starts: 01:00 UTC is 03:00 CEST", "SELECT timezone('Europe/Stockholm', "
     "TIMESTAMPTZ '2026-03-29 01:00:00+00')", T(2026, 3, 29, 3, 0),
     "operating hours of the day clocks go forward (23 h)"),
    ("DST ends: 00:30 and 01:30 UTC are both 02:30", "SELECT [timezone('Europe/Stockholm', "
     "TIMESTAMPTZ '2026-10-25 00:30:00+00'), timezone('Europe/Stockholm', "
     "TIMESTAMPTZ '2026-10-25 01:30:00+00')]", [T(2026, 10, 25, 2, 30)] * 2,
     "operating hours of the day clocks go back (25 h)"),
    ("Chicago DST starts", "SELECT timezone('America/Chicago', "
     "TIMESTAMPTZ '2026-03-08 08:00:00+00')", T(2026, 3, 8, 3, 0),
     "machine_day.day of machines in US zones"),
    ("a NULL zone gives NULL", "SELECT timezone(NULL, TIMESTAMPTZ '2026-03-02 23:40:00+00')",
     None, "views._local_day sends NULL zones down the UTC path first"),
    ("'UTC' is a zone", "SELECT timezone('UTC', TIMESTAMPTZ '2026-03-02 23:40:00+00')",
     T(2026, 3, 2, 23, 40), "machines.tz = 'UTC'; export's UTC day partition"),
    ("strftime of a UTC wall time", "SELECT strftime(TIMESTAMPTZ '2026-03-02 23:59:59+00' "
     "AT TIME ZONE 'UTC', '%Y-%m-%d')", "2026-03-02",
     "export.py: the Parquet day=YYYY-MM-DD partition"),
]


@pytest.fixture(scope="module")
def con():
    c = duckdb.connect()
    yield c
    c.close()


def _check(con, what, sql, want, needs):
    got = con.execute(sql).fetchall()[0][0]
    if isinstance(want, float) and isinstance(got, int | float):
        ok = got == pytest.approx(want, abs=1e-9) and isinstance(got, float)
    else:
        ok = got == want and type(got) is type(want)
    assert ok, (f"DuckDB {duckdb.__version__} changed: {what}: `{sql}` gives {got!r} "
                f"({type(got).__name__}), was {want!r}; depends on it: {needs}")


@pytest.mark.parametrize("what,sql,want,needs", CASES, ids=[c[0] for c in CASES])
def test_semantics(con, what, sql, want, needs):
    _check(con, what, sql, want, needs)


@pytest.mark.parametrize("what,sql,want,needs", [c for c in CASES if "zone" in c[1].lower()
                                                 or "epoch" in c[1]],
                         ids=[c[0] for c in CASES if "zone" in c[1].lower() or "epoch" in c[1]])
def test_independent_of_the_session_time_zone(what, sql, want, needs):
    """The office may run with any TimeZone setting: the day math must not follow it."""
    c = duckdb.connect()
    try:
        c.execute("SET TimeZone = 'Asia/Tokyo'").fetchall()
        _check(c, what + " (session TimeZone Asia/Tokyo)", sql, want, needs)
    finally:
        c.close()


def test_unknown_zone_is_an_error(con):
    """A zone DuckDB does not know fails the query (machines --tz checks it before
    storing one: collector.store.check_zone)."""
    with pytest.raises(duckdb.Error, match="Unknown TimeZone"):
        con.execute("SELECT timezone('Europe/Stokholm', now())").fetchall()


def test_date_plus_bigint_does_not_bind(con):
    """Why views._local_day casts day numbers to INTEGER."""
    with pytest.raises(duckdb.BinderException):
        con.execute("SELECT DATE '1970-01-01' + 20514::BIGINT").fetchall()


def test_add_column_if_not_exists(con):
    """Store opens a file from before time zones with this (twice is a no-op)."""
    con.execute("CREATE TABLE m (a INTEGER)").fetchall()
    for _ in range(2):
        con.execute("ALTER TABLE m ADD COLUMN IF NOT EXISTS tz VARCHAR").fetchall()
    assert [r[0] for r in con.execute("DESCRIBE m").fetchall()] == ["a", "tz"]
