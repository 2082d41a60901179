"""Days are the machine's local calendar days, floored: cycle_facts, machine_day and
machine_week on a real DuckDB file, rows stored through the Store API."""

from __future__ import annotations

import datetime as dt
from zoneinfo import ZoneInfo

import duckdb
import pytest

from collector.store.db import Store
from shared import wire

D = dt.date
ZONES = ["UTC", "Europe/Stockholm", "America/Chicago"]
TIMES = [(0, 0), (11, 59), (12, 0), (13, 10), (23, 59)]


def at(zone: str, y: int, mo: int, d: int, h: int = 0, mi: int = 0) -> float:
    """Unix seconds of a local wall time in ``zone``."""
    return dt.datetime(y, mo, d, h, mi, tzinfo=ZoneInfo(zone)).timestamp()


def cycle(seq: int, start: float, kind: str = "short_loading", load: float = 5.0,
          length: float = 30.0) -> wire.CycleSummary:
    return wire.CycleSummary(seq, kind, start, start + length, "flbfub", 3.0,
                             load if kind.endswith("loading") else None, 0.1)


def hour(h: float, logged: float = 3600.0) -> wire.OperatingHour:
    return wire.OperatingHour("src", int(h), logged, logged, 10.0)


def fleet(path, zone: str | None, cycles=(), hours=(), machine: str = "m1") -> Store:
    st = Store(path)
    now = 1.78e9
    st.upsert_machine(wire.Hello(1, "c", machine, "L120", 6.0, "t"), now)
    if zone is not None:
        st.set_machine_tz(machine, zone)
    st.insert_cycles([("c", machine, c) for c in cycles], now)
    st.upsert_operating([("c", machine, h) for h in hours], now)
    return st


def days(st: Store, col: str = "loads", view: str = "machine_day", key: str = "day"):
    return dict(st.con.execute(f"SELECT {key}, {col} FROM {view} ORDER BY 1").fetchall())


@pytest.mark.parametrize("zone", ZONES)
@pytest.mark.parametrize("date", [D(2026, 1, 15), D(2026, 6, 10)])
def test_cycles_land_on_their_local_day(tmp_path, zone, date):
    """00:00, 11:59, 12:00, 13:10 and 23:59 local all count on that local day."""
    cs = [cycle(i, at(zone, date.year, date.month, date.day, h, m))
          for i, (h, m) in enumerate(TIMES)]
    st = fleet(tmp_path / "f.duckdb", zone, cs)
    try:
        assert days(st) == {date: 5}
        facts = st.con.execute("SELECT seq, day, week FROM cycle_facts ORDER BY seq").fetchall()
        monday = date - dt.timedelta(days=date.weekday())
        assert facts == [(i, date, monday) for i in range(5)], zone
        # and each alone on the days before and after: nothing spills over
        st.insert_cycles([("c", "m1", cycle(10 * sign + i, at(zone, date.year, date.month,
                                                                date.day, h, m) + sign * 86400))
                          for i, (h, m) in enumerate(TIMES) for sign in (-1, 1)], 1.78e9)
        day = dt.timedelta(days=1)
        assert days(st) == {date - day: 5, date: 5, date + day: 5}
    finally:
        st.close()


def test_the_default_zone_is_utc(tmp_path):
    """A machine without a zone (or without a registry row at all) counts UTC days."""
    cs = [cycle(i, at("UTC", 2026, 3, 2, h, m)) for i, (h, m) in enumerate(TIMES)]
    st = fleet(tmp_path / "f.duckdb", None, cs)
    try:
        st.insert_cycles([("c", "unregistered", c) for c in cs], 1.78e9)
        assert st.con.execute("SELECT machine_id, day, loads FROM machine_day ORDER BY 1"
                              ).fetchall() == [("m1", D(2026, 3, 2), 5),
                                               ("unregistered", D(2026, 3, 2), 5)]
    finally:
        st.close()


@pytest.mark.parametrize("zone,change,length", [
    ("Europe/Stockholm", D(2026, 3, 29), 23), ("Europe/Stockholm", D(2026, 10, 25), 25),
    ("America/Chicago", D(2026, 3, 8), 23), ("America/Chicago", D(2026, 11, 1), 25),
    ("UTC", D(2026, 3, 29), 24)])
def test_operating_hours_across_a_dst_change(tmp_path, zone, change, length):
    """Every UTC hour operated for three days: the local day of a DST change has 23 or
    25 hours, its neighbours 24; cycles at 01:59 and 03:00 local count on it."""
    h0 = int(at("UTC", change.year, change.month, change.day)) - 2 * 86400
    hours = [hour(h0 + 3600 * k) for k in range(5 * 24)]
    cs = [cycle(0, at(zone, change.year, change.month, change.day, 1, 59)),
          cycle(1, at(zone, change.year, change.month, change.day, 3, 0))]
    st = fleet(tmp_path / "f.duckdb", zone, cs, hours)
    try:
        h = days(st, "hours")
        day = dt.timedelta(days=1)
        assert h[change] == length
        assert h[change - day] == h[change + day] == 24
        assert sum(h.values()) == 5 * 24
        assert days(st)[change] == 2
        assert st.con.execute("SELECT DISTINCT day FROM cycle_facts").fetchall() == [(change,)]
    finally:
        st.close()


@pytest.mark.parametrize("zone", ZONES)
def test_a_shift_over_local_midnight(tmp_path, zone):
    """A night shift 20:00-04:00 local: the cycles and operating hours before midnight
    count on day D, those after on D + 1."""
    start = at(zone, 2026, 2, 10, 20)
    cs = [cycle(i, start + 600 * i) for i in range(48)]            # 8 h, every 10 min
    hours = [hour(start + 3600 * k, 3000.0) for k in range(8)]     # on the UTC hour
    for z in ZONES:                                                # every zone here: whole hours
        assert at(z, 2026, 2, 10, 20) % 3600 == 0
    st = fleet(tmp_path / "f.duckdb", zone, cs, hours)
    try:
        d, d1 = D(2026, 2, 10), D(2026, 2, 11)
        assert days(st) == {d: 24, d1: 24}
        assert days(st, "hours") == {d: 4 * 3000 / 3600, d1: 4 * 3000 / 3600}
        assert days(st, "measured") == {d: True, d1: True}
        assert days(st, "count(*)", "cycle_facts GROUP BY day") == {d: 24, d1: 24}
    finally:
        st.close()


@pytest.mark.parametrize("zone,splits", [
    ("Asia/Kolkata", 3), ("America/St_Johns", 3), ("Australia/Adelaide", 3),
    ("Asia/Kathmandu", 3), ("Pacific/Chatham", 3), ("Australia/Lord_Howe", 1),
    ("Europe/Stockholm", 0), ("UTC", 0)])
def test_an_hour_over_local_midnight_is_split(tmp_path, zone, splits):
    """In a zone off the whole hour, local midnight falls inside a UTC hour: the hour's
    seconds, running time and fuel go to the two days in proportion to the part of the
    hour on each, and both days are measured (the day after is not given its cycles'
    span on top: that counted the time after midnight twice)."""
    day, split = dt.timedelta(days=1), 0
    for d in (D(2026, 1, 20), D(2026, 7, 20), D(2040, 1, 20)):        # DST or not; past 2038
        midnight = at(zone, d.year, d.month, d.day) + 86400
        h0 = int(midnight - 1) // 3600 * 3600                           # the hour before it
        before = (midnight - h0) / 3600                                 # 1.0: on the hour
        assert before in (0.25, 0.5, 1.0), (zone, d, before)            # (45 min: Chatham 45')
        cs = [cycle(i, h0 + 60 * i + 1) for i in range(50)]             # 50 min of cycles
        st = fleet(tmp_path / f"{zone.replace('/', '_')}{d.year}{d.month}.duckdb", zone, cs,
                   [wire.OperatingHour("src", h0, 3600.0, 1800.0, 12.0)])
        try:
            h, fuel = days(st, "hours"), days(st, "fuel_total")
            engine, measured = days(st, "engine_h"), days(st, "measured")
            assert sum(days(st).values()) == 50
            assert st.con.execute("SELECT operating_h, engine_h, fuel_total_l "
                                  "FROM machine_profile").fetchall() == [
                pytest.approx((1.0, 0.5, 12.0))]
            if before == 1.0:
                assert h == {d: 1.0} and fuel == {d: 12.0} and engine == {d: 0.5}
                continue
            split += 1
            assert h == pytest.approx({d: before, d + day: 1.0 - before}), (zone, d)
            assert fuel == pytest.approx({d: 12.0 * before, d + day: 12.0 * (1 - before)})
            assert engine == pytest.approx({d: 0.5 * before, d + day: 0.5 * (1 - before)})
            assert measured == {d: True, d + day: True}
        finally:
            st.close()
    assert split == splits


@pytest.mark.parametrize("zone,around", [
    ("America/Goose_Bay", D(2006, 10, 29)), ("America/Moncton", D(2006, 10, 29)),
    ("America/St_Johns", D(2006, 10, 29)), ("America/St_Johns", D(2006, 4, 2)),
    ("Asia/Tehran", D(2008, 3, 21)), ("Asia/Tehran", D(2008, 9, 21)),
    ("Australia/Lord_Howe", D(2020, 4, 5)), ("Australia/Lord_Howe", D(2020, 10, 4)),
    ("Pacific/Chatham", D(2021, 4, 4)), ("Pacific/Apia", D(2011, 12, 30)),
    ("Asia/Kathmandu", D(2024, 6, 1)), ("Europe/Stockholm", D(2025, 3, 30))])
def test_every_hour_is_shared_by_the_local_day_of_each_of_its_minutes(tmp_path, zone,
                                                                      around):
    """Every UTC hour of four days around a clock change or a midnight off the whole
    hour, logged whole: each local day gets the minutes of those hours that fall on it
    (the day of each minute by Python's zoneinfo), whatever the change: forward or back,
    across local midnight and back (Goose Bay and St John's changed at 00:01), at 24:00
    (Tehran), by 30 minutes (Lord Howe), a day skipped (Apia)."""
    t0 = int(dt.datetime(around.year, around.month, around.day, tzinfo=dt.UTC).timestamp())
    hours = [t0 + 3600 * (k - 48) for k in range(96)]
    want: dict[dt.date, float] = {}
    for h in hours:
        for m in range(60):
            day = dt.datetime.fromtimestamp(h + 60 * m, ZoneInfo(zone)).date()
            want[day] = want.get(day, 0.0) + 1 / 60
    st = fleet(tmp_path / "f.duckdb", zone, (), [hour(h) for h in hours])
    try:
        got = days(st, "hours")
        assert got.keys() == want.keys() and got == pytest.approx(want, abs=1e-9), zone
        assert sum(got.values()) == pytest.approx(96.0)
    finally:
        st.close()


@pytest.mark.parametrize("zone", ZONES)
def test_week_boundaries_are_local(tmp_path, zone):
    """Sunday 23:59 local is in the week before Monday 00:00 local (ISO: Monday first)."""
    cs = [cycle(0, at(zone, 2026, 3, 1, 23, 59)), cycle(1, at(zone, 2026, 3, 2, 0, 0)),
          cycle(2, at(zone, 2026, 3, 8, 23, 59)), cycle(3, at(zone, 2026, 3, 9, 0, 0))]
    st = fleet(tmp_path / "f.duckdb", zone, cs)
    try:
        facts = st.con.execute("SELECT seq, day, week FROM cycle_facts ORDER BY seq").fetchall()
        assert facts == [(0, D(2026, 3, 1), D(2026, 2, 23)), (1, D(2026, 3, 2), D(2026, 3, 2)),
                         (2, D(2026, 3, 8), D(2026, 3, 2)), (3, D(2026, 3, 9), D(2026, 3, 9))]
        assert days(st, "loads", "machine_week", "week") == {
            D(2026, 2, 23): 1, D(2026, 3, 2): 2, D(2026, 3, 9): 1}
        assert days(st, "week") == {D(2026, 3, 1): D(2026, 2, 23), D(2026, 3, 2): D(2026, 3, 2),
                                    D(2026, 3, 8): D(2026, 3, 2), D(2026, 3, 9): D(2026, 3, 9)}
    finally:
        st.close()


def test_report_and_profiles_follow_the_local_days(tmp_path):
    """The report's daily chart reads machine_day; machine_profile sums its local days."""
    from collector.query.run import run_sql
    zone = "America/Chicago"
    cs = [cycle(i, at(zone, 2026, 1, 15, 20) + 600 * i) for i in range(12)]  # 20:00-21:50
    st = fleet(tmp_path / "f.duckdb", zone, cs)
    st.close()
    res = run_sql(str(tmp_path / "f.duckdb"), "SELECT day, sum(tonnes) AS tonnes FROM "
                  "machine_day WHERE customer_id = 'c' GROUP BY day ORDER BY day")
    assert res.rows == [["2026-01-15", 60.0]]       # in UTC these are on 16 January
    res = run_sql(str(tmp_path / "f.duckdb"), "SELECT loads, tonnes FROM machine_profile")
    assert res.rows == [[12, 60.0]]


def test_hello_keeps_the_zone(tmp_path):
    """An agent's hello updates model and max load, never the office's time zone."""
    st = fleet(tmp_path / "f.duckdb", "Europe/Stockholm")
    try:
        st.upsert_machine(wire.Hello(1, "c", "m1", "L150", 7.5, "t2"), 1.79e9)
        assert st.con.execute("SELECT model, max_load, tz FROM machines").fetchall() == [
            ("L150", 7.5, "Europe/Stockholm")]
        with pytest.raises(ValueError, match="unknown time zone 'Europe/Stokholm'"):
            st.set_machine_tz("m1", "Europe/Stokholm")
        with pytest.raises(ValueError, match="no machine 'm9'"):
            st.set_machine_tz("m9", "UTC")
    finally:
        st.close()


OLD_MACHINES = """
CREATE TABLE machines (
    machine_id  VARCHAR PRIMARY KEY,
    customer_id VARCHAR NOT NULL,
    model       VARCHAR,
    max_load    DOUBLE,
    software    VARCHAR,
    first_seen  TIMESTAMPTZ,
    last_seen   TIMESTAMPTZ
)"""


def old_file(path) -> None:
    """A database of the release before time zones: machines without ``tz``."""
    from collector.store.schema import table_ddl
    con = duckdb.connect(str(path))
    con.execute(table_ddl()["cycles"]).fetchall()
    con.execute("ALTER TABLE cycles DROP COLUMN IF EXISTS load_sd").fetchall()  # schema 3
    con.execute(table_ddl()["operating"]).fetchall()
    con.execute(OLD_MACHINES).fetchall()
    con.execute("INSERT INTO machines VALUES ('m1', 'c', 'L120', 6.0, 't', "
                "to_timestamp(1.77e9), to_timestamp(1.77e9))").fetchall()
    con.execute("INSERT INTO cycles VALUES ('c', 'm1', 0, 'short_loading', "
                "TIMESTAMPTZ '2026-03-02 23:30:00+00', TIMESTAMPTZ '2026-03-02 23:30:30+00', "
                "'flbfub', 3.0, 5.0, 0.1, 0, NULL, now())").fetchall()
    con.close()


def test_an_old_database_file(tmp_path):
    """A file without machines.tz reads as UTC days, read-only (sql, tenant sql); the new
    Store adds the column, keeps the rows and the zone then counts."""
    from collector.query.run import run_sql
    db = tmp_path / "old.duckdb"
    old_file(db)
    q = "SELECT day, loads FROM machine_day"
    assert run_sql(str(db), q).rows == [["2026-03-02", 1]]
    assert run_sql(str(db), q, customer="c").rows == [["2026-03-02", 1]]
    assert run_sql(str(db), "SELECT day FROM cycle_facts").rows == [["2026-03-02"]]
    st = Store(db)
    try:
        assert st.con.execute("SELECT machine_id, model, tz FROM machines").fetchall() == [
            ("m1", "L120", None)]
        st.upsert_machine(wire.Hello(1, "c", "m1", "L150", 6.0, "t"), 1.78e9)
        st.set_machine_tz("m1", "Europe/Stockholm")
        assert days(st) == {D(2026, 3, 3): 1}
    finally:
        st.close()
    assert run_sql(str(db), q).rows == [["2026-03-03", 1]]
    assert run_sql(str(db), q, customer="c").rows == [["2026-03-03", 1]]


def test_export_partitions_by_utc_day(tmp_path):
    """The Parquet tree is partitioned by the UTC day (floored), whatever the machine's
    zone: a zone set later moves no file."""
    from collector.publish.export import export_parquet
    cs = [cycle(0, at("UTC", 2026, 3, 2, 12, 0)), cycle(1, at("UTC", 2026, 3, 2, 23, 59)),
          cycle(2, at("UTC", 2026, 3, 3, 0, 0))]
    st = fleet(tmp_path / "f.duckdb", "America/Chicago", cs)
    try:
        assert export_parquet(st.con, tmp_path / "out") == 3
    finally:
        st.close()
    parts = sorted(p.parent.name for p in (tmp_path / "out" / "cycles").glob("*/*/*.parquet"))
    assert parts == ["day=2026-03-02", "day=2026-03-03"]
    con = duckdb.connect()
    got = con.execute("SELECT seq, day, local_day FROM read_parquet(?, hive_partitioning "
                      "= true) ORDER BY seq",
                      [str(tmp_path / "out/cycles/*/*/*.parquet")]).fetchall()
    # each row also says its machine's local day (Chicago: UTC-6 in early March)
    assert [(s, str(d), str(ld)) for s, d, ld in got] == [
        (0, "2026-03-02", "2026-03-02"), (1, "2026-03-02", "2026-03-02"),
        (2, "2026-03-03", "2026-03-02")]


def machines_cli(db, *args: str):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "collector.cli", "machines", "--db", str(db),
                           *args], capture_output=True, text=True, timeout=60)


def test_machines_command(tmp_path):
    """`machines` lists the registry and sets a zone; an unknown zone or machine is a
    one-line error with exit status 2; an old file lists its machines as UTC."""
    import json
    db = tmp_path / "f.duckdb"
    fleet(db, None, [cycle(0, at("UTC", 2026, 3, 2, 23, 30))]).close()
    r = machines_cli(db)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split() == ["machine_id", "customer_id", "model", "max_load", "tz",
                                "first_seen", "last_seen", "oem_name", "serial_number", "pin"]
    assert lines[2].split()[:5] == ["m1", "c", "L120", "6", "UTC"] and lines[3] == "(1 row)"
    r = machines_cli(db, "--tz", "m1", "America/Chicago")
    assert (r.returncode, r.stdout.strip()) == (0, "machine m1: time zone America/Chicago")
    row = json.loads(machines_cli(db, "--json").stdout)
    assert row["tz"] == "America/Chicago" and row["first_seen"].startswith("2026-")
    from collector.query.run import run_sql
    assert run_sql(str(db), "SELECT day FROM machine_day").rows == [["2026-03-02"]]
    for args, msg in ((("m1", "Europe/Stokholm"), "error: unknown time zone 'Europe/Stokholm'"),
                      (("m1", "localtime"), "error: unknown time zone 'localtime'"),
                      (("m9", "UTC"), "error: no machine 'm9' in the registry")):
        r = machines_cli(db, "--tz", *args)
        assert r.returncode == 2 and r.stderr.startswith(msg), r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
    assert json.loads(machines_cli(db, "--json").stdout)["tz"] == "America/Chicago"
    r = machines_cli(tmp_path / "none.duckdb")
    assert r.returncode == 2 and "no such database" in r.stderr
    old_file(tmp_path / "old.duckdb")
    row = json.loads(machines_cli(tmp_path / "old.duckdb", "--json").stdout)
    assert (row["machine_id"], row["tz"]) == ("m1", "UTC")


def test_machines_command_through_a_running_collector(tmp_path):
    """While `serve` holds the file, `machines --tz` goes through the collector (its
    ingest thread writes it); the views follow at once, and errors come back as such."""
    import json

    from tests.fleet import Procs, free_port, sql
    db = tmp_path / "f.duckdb"
    fleet(db, None, [cycle(0, at("UTC", 2026, 3, 2, 23, 30))]).close()
    procs = Procs(tmp_path)
    try:
        port = free_port()
        col = procs.collector(db, port)
        r = machines_cli(db, "--tz", "m1", "Europe/Stockholm")
        assert (r.returncode, r.stdout.strip()) == (0, "machine m1: time zone Europe/Stockholm"), \
            r.stderr
        assert json.loads(machines_cli(db, "--json").stdout)["tz"] == "Europe/Stockholm"
        assert sql(db, "SELECT day FROM machine_day") == [["2026-03-03"]]
        r = machines_cli(db, "--tz", "m9", "UTC")
        assert r.returncode == 2 and r.stderr.startswith("error: no machine 'm9'"), r.stderr
        # the agent's hello and a batch through the same collector: the zone stays, and
        # the new cycle (00:30 in Stockholm, 23:30 UTC) counts on its local day
        import zenoh

        from shared.zconfig import agent_config
        with zenoh.open(agent_config([f"tcp/127.0.0.1:{port}"])) as s:
            for key, msg in ((wire.keys.hello("c", "m1"),
                              wire.Hello(1, "c", "m1", "L150", 7.0, "t2")),
                             (wire.keys.ingest("c", "m1"), wire.IngestBatch(
                                 1, "c", "m1", [cycle(1, at("UTC", 2026, 3, 9, 23, 30))]))):
                replies = [wire.decode(r.ok.payload.to_bytes())
                           for r in s.get(key, payload=wire.encode(msg), timeout=10)
                           if r.ok is not None]
                assert [type(r) for r in replies] == [wire.Ack], replies
        row = json.loads(machines_cli(db, "--json").stdout)
        assert (row["model"], row["tz"]) == ("L150", "Europe/Stockholm")
        assert sql(db, "SELECT day FROM machine_day ORDER BY day") == [["2026-03-03"],
                                                                     ["2026-03-10"]]
        assert procs.term(col) == 0
    finally:
        procs.cleanup()
    st = Store(db)
    try:
        assert st.con.execute("SELECT tz FROM machines").fetchall() == [("Europe/Stockholm",)]
    finally:
        st.close()
