"""Local days from the zones' offsets hour by hour (collector/usage/zone_hours.py) are the
views' local days (``local_day``: ICU's rules for every instant), to the microsecond
either side of every quarter of an hour through two years, in zones whose offsets are
half and three quarters of an hour, whose daylight saving is 30 minutes, whose changes
fall inside a UTC hour (Tehran's, until 2022, at local midnight: there a wrong offset
moves the day), and that changed their rules or skipped a day."""

from __future__ import annotations

import duckdb
import pytest

from collector.usage.views import local_day
from collector.usage.zone_hours import local_day_by_hour, zone_hour, zone_hours_sql

ZONES = ["Europe/Stockholm", "America/Chicago", "Asia/Kolkata", "Asia/Kathmandu",
         "Australia/Adelaide", "Australia/Lord_Howe", "Pacific/Chatham", "America/St_Johns",
         "Africa/Casablanca", "Pacific/Apia", "America/Caracas", "America/Sao_Paulo",
         "Asia/Tehran", "UTC"]


@pytest.fixture(scope="module")
def con():
    c = duckdb.connect(":memory:")
    c.execute("CREATE TABLE machines (machine_id VARCHAR, tz VARCHAR)")
    c.executemany("INSERT INTO machines VALUES (?, ?)",
                  [[f"M{i}", z] for i, z in enumerate(ZONES)] + [["U", None]])
    # every quarter hour of 2011 (Apia skipped 30 December, Casablanca's Ramadan breaks)
    # and of 2026, one microsecond either side and the quarter itself
    c.execute("""
        CREATE TABLE cycles AS
        SELECT m.machine_id, to_timestamp(q * 900) + to_microseconds(d) AS started_at
        FROM machines m,
             (SELECT unnest(range(1293840000 // 900, 1325376000 // 900)) AS q UNION ALL
              SELECT unnest(range(1767225600 // 900, 1798761600 // 900))),
             (SELECT unnest([-1, 0, 1]) AS d)""")
    c.execute(zone_hours_sql("zh"))
    yield c
    c.close()


def test_every_instant_has_the_views_local_day(con):
    fast = local_day_by_hour("c.started_at", "m.tz", "z")
    wrong = con.execute(f"""
        SELECT m.tz, c.started_at, {local_day('c.started_at')} AS want, {fast} AS got
        FROM cycles c JOIN machines m USING (machine_id)
        LEFT JOIN zh z ON z.tz = m.tz AND z.h = {zone_hour('c.started_at')}
        WHERE want IS DISTINCT FROM got LIMIT 5""").fetchall()
    assert wrong == []
    assert con.execute("SELECT count(*) FROM cycles").fetchall()[0][0] > 1_000_000


def test_an_hour_with_a_change_inside_has_no_offset(con):
    """Lord Howe moves by 30 minutes at 2:00 local: in October at 15:30 UTC, inside the
    hour, which goes through ICU; in April at 15:00 UTC, on the hour, so both hours
    keep an offset. Adelaide changes at 16:30 UTC both ways, Stockholm on the hour
    (01:00 UTC). UTC has no rows."""
    def off(tz, utc):
        return con.execute("SELECT off_us FROM zh WHERE tz = ? AND h = CAST(epoch("
                           "CAST(? AS TIMESTAMPTZ)) // 3600 AS BIGINT)", [tz, utc]).fetchall()
    hours = 3600 * 10**6
    assert off("Australia/Lord_Howe", "2026-10-03 15:00:00+00") == [(None,)]
    assert off("Australia/Lord_Howe", "2026-10-03 14:00:00+00") == [(int(10.5 * hours),)]
    assert off("Australia/Lord_Howe", "2026-10-03 16:00:00+00") == [(11 * hours,)]
    assert off("Australia/Lord_Howe", "2026-04-04 14:00:00+00") == [(11 * hours,)]
    assert off("Australia/Lord_Howe", "2026-04-04 15:00:00+00") == [(int(10.5 * hours),)]
    assert off("Europe/Stockholm", "2026-03-29 00:00:00+00") == [(hours,)]
    assert off("Europe/Stockholm", "2026-03-29 01:00:00+00") == [(2 * hours,)]
    assert con.execute("SELECT count(*) FROM zh WHERE tz = 'UTC' OR tz IS NULL"
                       ).fetchall() == [(0,)]
    nulls = dict(con.execute("SELECT tz, count(*) FROM zh WHERE off_us IS NULL GROUP BY tz"
                             ).fetchall())
    # each year: Lord Howe's October change, Adelaide's two, St John's two; Tehran's
    # two in 2011
    assert nulls == {"Australia/Lord_Howe": 2, "Australia/Adelaide": 4,
                     "America/St_Johns": 4, "Asia/Tehran": 2}
    # Tehran fell back at midnight local (19:30 UTC): 19:45 UTC is 23:15 of the day before
    day = con.execute(f"""
        SELECT {local_day_by_hour("t", "'Asia/Tehran'", "z")}
        FROM (SELECT TIMESTAMPTZ '2011-09-21 19:45:00+00' AS t) LEFT JOIN zh z
             ON z.tz = 'Asia/Tehran' AND z.h = {zone_hour("t")}""").fetchall()
    assert day == [(15238,)]        # 2011-09-21


def test_centuries_away_the_day_is_still_exact():
    """A device with a wrong clock may send any year: the days and hours are counted in
    integers (a DOUBLE's division put the last microsecond before a local midnight on
    the next day from 1684 back and 2255 on), and the table holds only the hours of a
    zone's own machines' cycles."""
    c = duckdb.connect(":memory:")
    try:
        c.execute("CREATE TABLE machines AS SELECT * FROM (VALUES ('K', 'Asia/Kolkata'), "
                  "('S', 'Europe/Stockholm'), ('U', 'UTC')) m(machine_id, tz)")
        c.execute("""
            CREATE TABLE cycles AS
            SELECT machine_id, timezone(tz, make_timestamp(y, 6, 1, 0, 0, 0))
                               + to_microseconds(d) AS started_at
            FROM machines, (SELECT unnest(range(1600, 2401, 50)) AS y),
                 (SELECT unnest([-1, 0]) AS d)""")
        c.execute(zone_hours_sql("zh"))
        # the hours of the two zoned machines' 68 cycles, none of the UTC one's
        n, zones = c.execute("SELECT count(*), list(DISTINCT tz ORDER BY tz) FROM zh"
                             ).fetchall()[0]
        assert 34 <= n <= 68 and zones == ["Asia/Kolkata", "Europe/Stockholm"]
        fast = local_day_by_hour("c.started_at", "m.tz", "z")
        got = c.execute(f"""
            SELECT m.tz, c.started_at, {local_day('c.started_at')} AS want, {fast} AS got
            FROM cycles c JOIN machines m USING (machine_id)
            LEFT JOIN zh z ON z.tz = m.tz AND z.h = {zone_hour('c.started_at')}
            WHERE m.tz <> 'UTC'""").fetchall()
        assert len(got) == 2 * 17 * 2 and [r for r in got if r[2] != r[3]] == []
    finally:
        c.close()
