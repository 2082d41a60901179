"""The lake (collector/publish/lake.py): every view over the exported Parquet equals the same view
over the DuckDB file, row for row, for one collector and for two exporting into one
lake; exports are incremental, idempotent and atomic; old files and old lakes read."""

from __future__ import annotations

import datetime as dt
import json
import random
import subprocess
import sys
from pathlib import Path

import duckdb
import pytest

from collector.publish import lake as lake_mod
from collector.publish import lake_files, lake_read
from collector.publish.lake import export_lake, shard_of
from collector.publish.lake_read import open_lake
from collector.store.db import Store
from collector.usage.views import VIEWS
from shared import wire

NOW = 1.7747e9                     # received_at / first_seen of the built fleets
T0 = dt.datetime(2026, 3, 27, 21, 0, tzinfo=dt.UTC).timestamp()   # Stockholm DST: 29 March
KINDS = ["short_loading", "short_loading", "long_loading", "cleaning", "dormant"]

#: customer: {machine: time zone (None: never set, UTC)}
SHARD_A = {"acme": {"A1": "Europe/Stockholm", "A2": None, "A3": "America/Chicago"},
           "gravel": {"G1": "UTC"}}
SHARD_B = {"rockco": {"R1": "Asia/Kolkata", "R2": "America/Chicago"}, "007": {"B7": None}}


def build(st: Store, fleet: dict[str, dict[str, str | None]], seed: int) -> None:
    """A realistic little fleet: cycles of every kind over four days around midnights
    and a DST change, operating hours for all machines but one (it falls back to the
    span), one hour reported twice, one machine registered again with a new bucket, one
    machine that never said hello."""
    rnd = random.Random(seed)
    first = True
    for customer, machines in fleet.items():
        for machine, zone in machines.items():
            st.upsert_machine(wire.Hello(1, customer, machine, "L120", 6.0, "t1"), NOW)
            if zone is not None:
                st.set_machine_tz(machine, zone)
            cycles, t = [], T0 + rnd.uniform(0, 3600)
            for seq in range(150):
                kind = rnd.choice(KINDS)
                length = rnd.uniform(20, 300)
                load = round(rnd.uniform(2, 7), 3) if kind.endswith("loading") else None
                dist = None if kind == "dormant" or rnd.random() < 0.1 else \
                    round(rnd.uniform(1, 150), 2)
                op = rnd.choice(["op1", "op2", None])
                sd = None if load is None or rnd.random() < 0.2 else round(load * 0.08, 4)
                cycles.append(wire.CycleSummary(seq, kind, round(t, 3), round(t + length, 3),
                                                "flbfub", dist, load, round(length / 900, 4),
                                                0, op, load_sd=sd))
                t += length + rnd.uniform(5, 1800)
            st.insert_cycles([(customer, machine, c) for c in cycles], NOW)
            if machine.endswith("2"):
                continue                            # no operating reports: the span
            hours = range(int(T0 // 3600), int(t // 3600) + 1)
            st.upsert_operating([(customer, machine, wire.OperatingHour(
                "src", h * 3600, rnd.uniform(600, 3600), rnd.uniform(300, 3000),
                rnd.uniform(1, 20))) for h in hours], NOW)
            if first:                   # a later report of one hour replaces the first
                st.upsert_operating([(customer, machine, wire.OperatingHour(
                    "src", hours[5] * 3600, 1234.0, 1000.0, 9.5))], NOW + 60)
                # registered again: a bigger bucket, seen later
                st.upsert_machine(wire.Hello(1, customer, machine, "L150", 7.5, "t2"),
                                  NOW + 120)
                first = False
    # weighbridge tickets: most trucks weighed a few minutes after their last bucket
    # (a little heavier than estimated), some never, and one ticket no truck explains
    from collector.usage.tickets import MAX_LAG, MIN_LAG, Ticket, import_rows
    trucks = st.con.execute("SELECT customer_id, machine_id, epoch(last_at), tonnes FROM "
                            "truck_loads WHERE tonnes IS NOT NULL AND list_contains(?, "
                            "customer_id) ORDER BY machine_id, truck", [list(fleet)]).fetchall()
    tickets = [Ticket(i + 2, c, f"T{seed}-{i}", end + rnd.uniform(60, 600), t * 1.04,
                      f"H{i % 3}", m if i % 2 else None, MIN_LAG, MAX_LAG, "scale.csv")
               for i, (c, m, end, t) in enumerate(trucks) if rnd.random() < 0.7]
    customer = next(iter(fleet))
    tickets.append(Ticket(1, customer, f"T{seed}-lost", T0 - 86400, 30.0, None, None,
                          MIN_LAG, MAX_LAG, "scale.csv"))
    assert import_rows(st.con, tickets, NOW)["stored"] == len(tickets)
    # cycles of a machine the registry does not know (UTC, no max_load)
    st.insert_cycles([(customer, f"U{seed}", wire.CycleSummary(
        i, KINDS[i % 5], T0 + 900 * i, T0 + 900 * i + 60, "flbfub", 5.0,
        4.0 if i % 5 < 3 else None, 0.2)) for i in range(40)], NOW)


def names(con: duckdb.DuckDBPyConnection, tables: bool = True) -> list[str]:
    """Every view of the database, and the tables of the lake."""
    views = sorted(r[0] for r in con.execute(
        "SELECT view_name FROM duckdb_views() WHERE NOT internal").fetchall())
    assert set(VIEWS) | {"recommendations"} <= set(views)
    return views + [t for t in lake_mod.LAKE_TABLES if tables and t in {
        r[0] for r in con.execute("SELECT table_name FROM duckdb_tables()").fetchall()}]


def _norm(v):
    if isinstance(v, float):
        return float(f"{v:.12g}")       # sums in another order differ in the last bits
    if isinstance(v, list):
        return [_norm(x) for x in v]
    return v


def snapshot(con: duckdb.DuckDBPyConnection, name: str):
    cur = con.execute(name if name.startswith("SELECT") else f"SELECT * FROM {name}")
    cols = [(d[0], str(d[1])) for d in cur.description]
    rows = [tuple(_norm(v) for v in r) for r in cur.fetchall()]
    return cols, sorted(rows, key=repr)


def assert_same(db: duckdb.DuckDBPyConnection, lake: duckdb.DuckDBPyConnection,
                min_rows: int = 1, tables: bool = True) -> None:
    for name in names(db, tables):
        want, got = snapshot(db, name), snapshot(lake, name)
        assert got[0] == want[0], f"{name}: columns"
        assert len(got[1]) == len(want[1]), f"{name}: {len(got[1])} rows, {len(want[1])} wanted"
        assert len(want[1]) >= min_rows, f"{name}: no rows to compare"
        for a, b in zip(got[1], want[1], strict=True):
            assert a == b, f"{name}: {a} != {b}"


def summarised(con: duckdb.DuckDBPyConnection) -> bool:
    """machine_day over the lake groups the cycles' day summaries, not every cycle."""
    sql = con.execute("SELECT sql FROM duckdb_views() WHERE view_name = 'machine_day'"
                      ).fetchall()[0][0]
    return "cycle_days" in sql


def counted(con: duckdb.DuckDBPyConnection) -> bool:
    """machine_profile over the lake takes its distributions from the customers' counts,
    not from every loading cycle."""
    sql = con.execute("SELECT sql FROM duckdb_views() WHERE view_name = 'machine_profile'"
                      ).fetchall()[0][0]
    return "cycle_dists" in sql


def assert_lake_same(db: duckdb.DuckDBPyConnection, out: Path,
                     summaries: bool | None = None, why: str = "",
                     counts: bool | None = None) -> None:
    """Every view over the lake ``out`` equals the same view over ``db``; ``summaries``:
    machine_day over the lake groups the day summaries (True) or the cycles (False);
    ``counts`` (by default as ``summaries``): machine_profile's distributions are of the
    customers' counts (True) or of the cycles (False)."""
    con = open_lake(out)
    try:
        if summaries is not None:
            assert summarised(con) is summaries, why
        counts = summaries if counts is None else counts
        if counts is not None:
            assert counted(con) is counts, why
        assert_same(db, con)
    finally:
        con.close()


def assert_same_as_from_cycles(lake: duckdb.DuckDBPyConnection) -> None:
    """The views over the lake's day summaries and counts equal the views over its
    cycles."""
    views = ["machine_day", "machine_profile", "machine_week", "customer_profile",
             "recommendations"]
    got = [snapshot(lake, v) for v in views]
    lake.execute(f"CREATE OR REPLACE TEMP VIEW machine_day AS {VIEWS['machine_day']}"
                 ).fetchall()
    lake.execute("CREATE OR REPLACE TEMP VIEW machine_profile AS "
                 f"{VIEWS['machine_profile']}").fetchall()
    for v, g in zip(views, got, strict=True):
        assert g == snapshot(lake, v), v
    assert len(got[0][1]) > 10


def files(root: Path) -> dict[str, tuple[int, int]]:
    """Every Parquet file under ``root``: (inode, mtime_ns), to see which were rewritten."""
    return {str(p.relative_to(root)): (p.stat().st_ino, p.stat().st_mtime_ns)
            for p in root.rglob("*.parquet")}


def assert_files_as_listed(db: duckdb.DuckDBPyConnection, out: Path) -> None:
    """Each file holds what the manifest says (rows), every file is listed, and each
    cycle's local_day is the day the database's views count it on."""
    listed = set()
    for m in (out / "_manifests").glob("*.json"):
        for table, t in json.loads(m.read_text())["tables"].items():
            for part, p in t["partitions"].items():
                paths = [str(lake_files.table_dir(out, table) / part / f) for f in p["files"]]
                got = duckdb.sql(f"SELECT count(*) FROM read_parquet({paths})"
                                 ).fetchall()[0][0]
                assert got == p["rows"], (table, part)
                listed |= {str(lake_files.table_dir(Path(), table) / part / f)
                           for f in p["files"]}
    assert set(files(out)) == listed
    got = duckdb.sql(f"SELECT machine_id, seq, local_day FROM read_parquet("
                     f"'{out}/cycles/*/*/*.parquet')").fetchall()
    want = db.execute("SELECT machine_id, seq, day FROM cycle_facts").fetchall()
    assert sorted(got) == sorted(want)


@pytest.fixture
def shard_a(tmp_path):
    st = Store(tmp_path / "a.duckdb")
    build(st, SHARD_A, 1)
    yield st
    st.close()


def test_every_view_over_the_lake_equals_the_database(shard_a, tmp_path):
    out = tmp_path / "lake"
    stats = export_lake(shard_a.con, out)
    assert stats.rows("cycles") == 4 * 150 + 40 and stats.rows("machines") == 4
    assert stats.rows("operating") > 100 and stats.rows("tickets") > 20
    con = open_lake(out)
    try:
        assert summarised(con)
        assert_same(shard_a.con, con)
        # the zoned days really differ from the UTC ones here (else the test proves less)
        zoned = con.execute("SELECT count(*) FROM cycle_facts f JOIN cycles c USING "
                            "(machine_id, seq) WHERE f.day <> CAST(c.started_at AT TIME ZONE "
                            "'UTC' AS DATE)").fetchall()[0][0]
        assert zoned > 10
        # the hour reported twice is there once, with the later report's figures
        assert con.execute("SELECT count(*) FROM operating WHERE logged_s = 1234"
                           ).fetchall() == [(1,)]
        assert con.execute("SELECT max(n) FROM (SELECT count(*) AS n FROM operating "
                           "GROUP BY machine_id, source, hour)").fetchall() == [(1,)]
        assert con.execute("SELECT model, max_load FROM machines WHERE machine_id = 'A1'"
                           ).fetchall() == [("L150", 7.5)]
    finally:
        con.close()


def test_two_collectors_export_into_one_lake(shard_a, tmp_path):
    """Each collector (its own customers) exports into the same lake: the views over
    the lake equal the views over one database holding both."""
    b = Store(tmp_path / "b.duckdb")
    both = Store(tmp_path / "both.duckdb")
    try:
        build(b, SHARD_B, 2)
        build(both, SHARD_A, 1)
        build(both, SHARD_B, 2)
        out = tmp_path / "lake"
        assert shard_of(shard_a.con) != shard_of(b.con)
        export_lake(shard_a.con, out)
        export_lake(b.con, out)
        assert sorted(p.stem for p in (out / "_manifests").glob("*.json")) == \
            sorted([shard_of(shard_a.con), shard_of(b.con)])
        con = open_lake(out)
        try:
            assert summarised(con)
            assert_same(both.con, con)
            assert con.execute("SELECT count(DISTINCT customer_id) FROM machine_profile"
                               ).fetchall() == [(4,)]
        finally:
            con.close()
        # each shard's export again writes nothing, and leaves the other's files alone
        before = files(out)
        assert export_lake(b.con, out).written() == 0
        assert export_lake(shard_a.con, out).written() == 0
        assert files(out) == before
    finally:
        b.close()
        both.close()


def test_exports_are_incremental_and_idempotent(shard_a, tmp_path):
    out = tmp_path / "lake"
    first = export_lake(shard_a.con, out)
    assert first.written() == sum(t["partitions"] for t in first.tables.values())
    before = files(out)
    again = export_lake(shard_a.con, out)
    assert again.written() == 0 and files(out) == before            # nothing changed

    def check() -> dict[str, tuple[int, int]]:
        assert_lake_same(shard_a.con, out, summaries=True)
        return files(out)

    # more cycles of one machine on its last day: that one partition only
    last = shard_a.con.execute("SELECT max(seq), epoch(max(ended_at)) FROM cycles WHERE "
                               "machine_id = 'G1'").fetchall()[0]
    last_day = dt.datetime.fromtimestamp(last[1], dt.UTC).date()
    shard_a.insert_cycles([("gravel", "G1", wire.CycleSummary(
        last[0] + 1 + i, "short_loading", last[1] + 60 * i + 1, last[1] + 60 * i + 40,
        "flbfub", 3.0, 5.5, 0.1)) for i in range(3)], NOW + 300)
    s = export_lake(shard_a.con, out)
    assert s.tables["cycles"]["written"] == 1 and s.written() == 3, s.summary()
    assert s.tables["cycle_days"]["written"] == 1             # its day summaries with it
    assert s.tables["cycle_dists"]["written"] == 1            # and its customer's counts
    now = check()
    changed = {k for k in now if now[k] != before.get(k)}
    assert sorted(k.split("/")[:3] for k in changed) == [
        ["_internal", "cycle_days", "customer_id=gravel"],
        ["_internal", "cycle_dists", "customer_id=gravel"],
        ["cycles", "customer_id=gravel", f"day={last_day}"]]
    # an operating hour replaced by a later report: its partition, no duplicate row
    h = shard_a.con.execute("SELECT epoch(min(hour)) FROM operating WHERE machine_id = 'A3'"
                            ).fetchall()[0][0]
    shard_a.upsert_operating([("acme", "A3", wire.OperatingHour("src", int(h), 99.0, 98.0,
                                                                 0.5))], NOW + 400)
    s = export_lake(shard_a.con, out)
    assert s.tables["operating"]["written"] == 1 and s.written() == 1, s.summary()
    before = check()
    # a time zone set: the registry's partition and that machine's cycle partitions (their
    # local_day column), nobody else's
    shard_a.set_machine_tz("A2", "Pacific/Auckland")
    s = export_lake(shard_a.con, out)
    assert s.tables["machines"]["written"] == 1
    assert 0 < s.tables["cycles"]["written"] < s.tables["cycles"]["partitions"]
    assert s.tables["operating"]["written"] == 0
    before = check()
    assert_files_as_listed(shard_a.con, out)
    # a machine says hello again (a new bucket, seen later): the registry's partition only
    shard_a.upsert_machine(wire.Hello(1, "gravel", "G1", "L120", 6.4, "t9"), NOW + 500)
    s = export_lake(shard_a.con, out)
    assert s.tables["machines"]["written"] == 1 and s.written() == 1, s.summary()
    check()
    # rows gone from the database (an operator's cleanup): their partitions go too
    shard_a.con.execute("DELETE FROM operating WHERE customer_id = 'gravel'").fetchall()
    s = export_lake(shard_a.con, out)
    assert s.tables["operating"]["removed"] == 3 and s.written() == 0, s.summary()
    now = check()
    assert [k for k in before if k not in now] and \
        all(k.startswith("operating/customer_id=gravel/") for k in before if k not in now)
    assert not (out / "operating" / "customer_id=gravel").exists()
    assert export_lake(shard_a.con, out).written() == 0
    # a file removed by hand is written again at the next export
    next(iter(sorted((out / "cycles").glob("*/*/*.parquet")))).unlink()
    assert export_lake(shard_a.con, out).written() == 1
    check()


def test_a_crash_mid_export_leaves_a_readable_lake(shard_a, tmp_path, monkeypatch):
    """The export dies after placing some partitions: the lake reads (each row once, old
    or new), nothing half-written is visible, and the next export completes it."""
    out = tmp_path / "lake"
    export_lake(shard_a.con, out)
    shard_a.set_machine_tz("A1", "Asia/Tokyo")     # rewrites the registry and A1's cycles
    real, placed = lake_mod._place, []

    def dying(staged, final, shard, *synced):
        if len(placed) == 3:
            raise OSError("disk gone")
        placed.append(final)
        return real(staged, final, shard, *synced)

    monkeypatch.setattr(lake_mod, "_place", dying)
    with pytest.raises(OSError, match="disk gone"):
        export_lake(shard_a.con, out)
    assert len(placed) == 3
    assert not [p for p in out.rglob("*") if p.is_file() and p.suffix != ".parquet"
                and "_manifests" not in p.parts              # no staging leftovers
                and p.parent != out]                         # (views.sql, README.md)
    con = open_lake(out)
    try:
        assert con.execute("SELECT count(*), count(DISTINCT (machine_id, seq)) FROM cycles"
                           ).fetchall() == [(640, 640)]
    finally:
        con.close()
    monkeypatch.setattr(lake_mod, "_place", real)
    assert export_lake(shard_a.con, out).written() > 0
    assert_lake_same(shard_a.con, out)
    assert_files_as_listed(shard_a.con, out)
    assert export_lake(shard_a.con, out).written() == 0


@pytest.mark.parametrize("dies_at", ["cycle_days", "cycle_dists", "removing"])
def test_a_crash_before_the_summaries_or_counts_reads_the_cycles(shard_a, tmp_path,
                                                                 monkeypatch, dies_at):
    """More cycles of G1 on a day the lake has, and G1's first day deleted: the export
    dies after placing G1's new cycles, before their day summaries, before its
    customer's counts, or before removing the deleted day. Whatever the lake then holds,
    its views are those of its own cycles (the manifest written before any file was
    placed no longer lists the summaries and counts being replaced), and the next export
    brings it back to the database's, summaries and counts read."""
    out = tmp_path / "lake"
    export_lake(shard_a.con, out)
    last = shard_a.con.execute("SELECT max(seq), epoch(max(ended_at)) FROM cycles WHERE "
                               "machine_id = 'G1'").fetchall()[0]
    shard_a.insert_cycles([("gravel", "G1", wire.CycleSummary(
        last[0] + 1 + i, "short_loading", last[1] + 60 * i + 1, last[1] + 60 * i + 40,
        "flbfub", 0.2 + i / 50, 5.5, 0.1)) for i in range(60)], NOW + 300)
    shard_a.con.execute("DELETE FROM cycles WHERE customer_id = 'gravel' AND "
                        "floor(epoch(started_at) / 86400) = (SELECT min(floor(epoch("
                        "started_at) / 86400)) FROM cycles WHERE customer_id = 'gravel')"
                        ).fetchall()
    real_place, real_remove = lake_mod._place, lake_mod._remove_partition

    def place(staged, final, shard, *synced):
        if dies_at != "removing" and dies_at in final.parts:
            raise OSError("disk gone")
        return real_place(staged, final, shard, *synced)

    def remove(final, shard):
        if dies_at == "removing":
            raise OSError("disk gone")
        return real_remove(final, shard)

    monkeypatch.setattr(lake_mod, "_place", place)
    monkeypatch.setattr(lake_mod, "_remove_partition", remove)
    with pytest.raises(OSError, match="disk gone"):
        export_lake(shard_a.con, out)
    con = open_lake(out)
    try:
        assert not summarised(con) or dies_at == "cycle_dists"
        assert not counted(con)
        assert_same_as_from_cycles(con)
        g1 = con.execute("SELECT load_p10 FROM machine_profile WHERE machine_id = 'G1'"
                         ).fetchall()
        assert g1 == con.execute(f"SELECT load_p10 FROM ({VIEWS['machine_profile']}) "
                                 "WHERE machine_id = 'G1'").fetchall()
    finally:
        con.close()
    monkeypatch.setattr(lake_mod, "_place", real_place)
    monkeypatch.setattr(lake_mod, "_remove_partition", real_remove)
    assert export_lake(shard_a.con, out).written() > 0
    assert_lake_same(shard_a.con, out, summaries=True, counts=True)


def test_the_sweep_removes_only_this_shards_unlisted_files(shard_a, tmp_path, monkeypatch):
    """A file of this shard that no manifest lists (an export died before writing its
    manifest) goes at the next export; another collector's files and a file of the
    release before stay, and a directory another collector removes meanwhile is passed
    over."""
    out = tmp_path / "lake"
    export_lake(shard_a.con, out)
    shard = shard_of(shard_a.con)
    day = sorted((out / "cycles" / "customer_id=acme").iterdir())[0]
    listed = day / f"{shard}.parquet"
    stray, other = day / f"{shard}-7.parquet", day / "0123456789ab.parquet"
    new_day = out / "cycle_days" / "customer_id=acme" / "day=2020-01-01"
    new_day.mkdir(parents=True)             # the layout before: the sweep of that
    orphan = new_day / f"{shard}.parquet"
    for p in (stray, other, orphan):
        p.write_bytes(listed.read_bytes())
    gone_dir = out / "operating" / "customer_id=acme" / "day=2020-01-02"
    gone_dir.mkdir()
    real_scan = lake_files._scan

    def scan(d):
        if d == str(gone_dir):
            gone_dir.rmdir()            # another collector's cleanup
        return real_scan(d)

    monkeypatch.setattr(lake_files, "_scan", scan)
    assert export_lake(shard_a.con, out).written() == 0
    assert listed.exists() and other.exists()
    assert not stray.exists() and not orphan.exists() and not new_day.exists()
    other.unlink()
    assert_lake_same(shard_a.con, out, summaries=True, counts=True)


def test_exports_of_one_shard_run_one_at_a_time(shard_a, tmp_path):
    """Two exports of the same database at once (a serving collector may queue a second
    before the first is done) run one after the other: the lake is whole."""
    import threading
    out = tmp_path / "lake"
    export_lake(shard_a.con, out)
    shard_a.set_machine_tz("A1", "Asia/Tokyo")
    errors = []

    def run():
        try:
            export_lake(shard_a.con.cursor(), out)
        except Exception as e:          # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=run) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors and not any(t.is_alive() for t in threads)
    assert_lake_same(shard_a.con, out, summaries=True, counts=True)
    assert_files_as_listed(shard_a.con, out)


def test_a_lake_changed_while_opened_reads_the_cycles(shard_a, tmp_path, monkeypatch):
    """An export that runs while a reader checks the manifests (its files replaced
    under names the reader already listed): the reader groups the cycles."""
    out = tmp_path / "lake"
    export_lake(shard_a.con, out)
    real = lake_read._counted

    def counted_then_export(disk, manifests):
        ok = real(disk, manifests)
        shard_a.set_machine_tz("A1", "Asia/Tokyo")
        export_lake(shard_a.con, out)
        return ok

    monkeypatch.setattr(lake_read, "_counted", counted_then_export)
    con = open_lake(out)
    try:
        assert not summarised(con) and not counted(con)
    finally:
        con.close()
    monkeypatch.setattr(lake_read, "_counted", real)
    assert_lake_same(shard_a.con, out, summaries=True, counts=True)


def test_a_customer_without_loading_cycles_has_counts(tmp_path):
    """A customer whose machines only cleaned: its counts file holds no value, the lake
    reads the counts, and its machine gets no distributions, as over the database."""
    st = Store(tmp_path / "c.duckdb")
    try:
        build(st, SHARD_A, 1)
        st.con.execute("UPDATE cycles SET kind = 'cleaning' WHERE customer_id = 'gravel'"
                       ).fetchall()
        out = tmp_path / "lake"
        s = export_lake(st.con, out)
        assert s.tables["cycle_dists"]["partitions"] == 2
        assert duckdb.sql(f"SELECT q, n FROM read_parquet('{out}/_internal/cycle_dists/"
                          "customer_id=gravel/*.parquet')").fetchall() == [(0, 0)]
        assert_lake_same(st.con, out, summaries=True, counts=True)
        assert st.con.execute("SELECT count(*) FROM machine_profile WHERE customer_id = "
                              "'gravel' AND load_p10 IS NULL").fetchall()[0][0] > 0
    finally:
        st.close()


def test_a_machine_in_two_collectors_reads_once(shard_a, tmp_path):
    """A machine whose customer moved to another collector's part of the key space has
    a registry row in both: the lake reads its latest, once, so no cycle is counted
    twice through the registry."""
    b = Store(tmp_path / "b.duckdb")
    try:
        build(b, SHARD_B, 2)
        b.upsert_machine(wire.Hello(1, "rockco", "A1", "L180", 9.0, "t3"), NOW + 9999)
        b.insert_cycles([("rockco", "A1", wire.CycleSummary(
            1000 + i, "short_loading", T0 + 7 * 86400 + 60 * i, T0 + 7 * 86400 + 60 * i + 40,
            "flbfub", 3.0, 8.0, 0.1)) for i in range(5)], NOW + 9999)
        out = tmp_path / "lake"
        export_lake(shard_a.con, out)
        export_lake(b.con, out)
        con = open_lake(out)
        try:
            assert con.execute("SELECT customer_id, model, max_load FROM machines WHERE "
                               "machine_id = 'A1'").fetchall() == [("rockco", "L180", 9.0)]
            assert con.execute("SELECT count(*) FROM cycle_facts WHERE machine_id = 'A1'"
                               ).fetchall() == [(155,)]
            assert con.execute("SELECT count(*) FROM machines").fetchall() == [(7,)]
            # A1's day summaries of shard a were made in Stockholm time, the registry now
            # says UTC: its days come from its cycles, the others' from the summaries
            assert summarised(con)
            assert con.execute("SELECT DISTINCT machine_id FROM cycle_days a LEFT JOIN "
                               "machines m USING (machine_id) WHERE a.tz IS DISTINCT FROM "
                               "m.tz").fetchall() == [("A1",)]
            assert_same_as_from_cycles(con)
        finally:
            con.close()
    finally:
        b.close()


def test_a_customer_id_that_looks_like_a_date(tmp_path):
    """Partition values are text: a lake whose one customer is 2026-3-1 reads it as
    written (DuckDB guessing types reads the date 2026-03-01)."""
    st = Store(tmp_path / "n.duckdb")
    try:
        build(st, {"2026-3-1": {"B7": None, "D1": "Europe/Stockholm"}}, 3)
        export_lake(st.con, tmp_path / "lake")
        con = open_lake(tmp_path / "lake")
        try:
            assert_same(st.con, con)
            assert con.execute("SELECT DISTINCT customer_id FROM machine_profile ORDER BY 1"
                               ).fetchall() == [("2026-3-1",)]
            # the README's statement for DuckDB itself
            readme = duckdb.sql(
                f"SELECT customer_id, count(*) FROM read_parquet('{tmp_path}/lake/cycles/*/*/"
                "*.parquet', hive_partitioning = true, hive_types = {'customer_id': VARCHAR, "
                "'day': DATE}) GROUP BY 1").fetchall()
            assert readme == [("2026-3-1", 340)]
        finally:
            con.close()
    finally:
        st.close()


OLD_SCHEMA = """
CREATE TABLE cycles (customer_id VARCHAR NOT NULL, machine_id VARCHAR NOT NULL,
    seq BIGINT NOT NULL, kind VARCHAR NOT NULL, started_at TIMESTAMPTZ NOT NULL,
    ended_at TIMESTAMPTZ NOT NULL, events VARCHAR NOT NULL, distance DOUBLE, load DOUBLE,
    fuel DOUBLE NOT NULL, edits INTEGER NOT NULL DEFAULT 0, operator VARCHAR,
    received_at TIMESTAMPTZ NOT NULL, PRIMARY KEY (machine_id, seq));
CREATE TABLE machines (machine_id VARCHAR PRIMARY KEY, customer_id VARCHAR NOT NULL,
    model VARCHAR, max_load DOUBLE, software VARCHAR, first_seen TIMESTAMPTZ,
    last_seen TIMESTAMPTZ);
CREATE TABLE collector_state (key VARCHAR PRIMARY KEY, value BIGINT NOT NULL);
"""


def test_a_file_from_before_time_zones_and_operating_hours(tmp_path):
    """A database of an older collector (no operating table, no tz or AEMP columns)
    exports a lake whose registry files lack those columns: they read as NULL (UTC), the
    missing table as empty, and every view equals the views over the old file."""
    old = tmp_path / "old.duckdb"
    con = duckdb.connect(str(old))
    con.execute(OLD_SCHEMA)
    con.execute("INSERT INTO machines VALUES ('M1', 'acme', 'L120', 6.0, 't', "
                "to_timestamp(1.7e9), to_timestamp(1.7e9))")
    con.execute("INSERT INTO cycles SELECT 'acme', 'M1', i, ['short_loading', 'dormant', "
                "'long_loading'][1 + i % 3], to_timestamp(1.7e9 + 1000 * i), "
                "to_timestamp(1.7e9 + 1000 * i + 90), 'flbfub', 3.0, 4.0, 0.1, 0, NULL, "
                "to_timestamp(1.7e9) FROM range(300) t(i)")
    con.close()
    con = duckdb.connect(str(old), read_only=True)
    try:
        export_lake(con, tmp_path / "lake", shard="0123456789ab")
        from collector.usage.views import create_views
        create_views(con, temp=True)
        # the table it lacks: an empty file with this release's columns
        assert duckdb.sql(f"SELECT count(*) FROM read_parquet('{tmp_path}/lake/operating/"
                          "*/*/*.parquet')").fetchall() == [(0,)]
        lake = open_lake(tmp_path / "lake")
        try:
            assert_same(con, lake, min_rows=0, tables=False)
            assert lake.execute("SELECT tz, pin FROM machines").fetchall() == [(None, None)]
            assert snapshot(lake, "SELECT * EXCLUDE (tz, oem_name, serial_number, pin) FROM "
                            "machines") == snapshot(con, "machines")
            assert snapshot(lake, "SELECT * EXCLUDE (load_sd) FROM cycles") == \
                snapshot(con, "cycles")
            assert lake.execute("SELECT count(load_sd) FROM cycles").fetchall() == [(0,)]
        finally:
            lake.close()
    finally:
        con.close()


def test_an_old_collector_and_a_new_one_in_one_lake(shard_a, tmp_path):
    """Files of two shapes (an older collector's registry without tz and the AEMP
    fields beside this release's): each column is read by name, the missing ones NULL."""
    old = tmp_path / "old.duckdb"
    con = duckdb.connect(str(old))
    con.execute(OLD_SCHEMA)
    con.execute("INSERT INTO machines VALUES ('M1', 'old', 'L60', 3.0, 't', "
                "to_timestamp(1.7e9), to_timestamp(1.7e9))")
    con.execute("INSERT INTO cycles VALUES ('old', 'M1', 0, 'short_loading', "
                "to_timestamp(1.7e9), to_timestamp(1.7e9 + 60), 'flbfub', 3.0, 2.5, 0.1, 0, "
                "NULL, to_timestamp(1.7e9))")
    out = tmp_path / "lake"
    export_lake(con, out, shard="0123456789ab")
    con.close()
    export_lake(shard_a.con, out)
    lake = open_lake(out)
    try:
        got = lake.execute("SELECT machine_id, customer_id, model, max_load, tz FROM machines "
                           "ORDER BY machine_id").fetchall()
        assert got == [("A1", "acme", "L150", 7.5, "Europe/Stockholm"),
                       ("A2", "acme", "L120", 6.0, None),
                       ("A3", "acme", "L120", 6.0, "America/Chicago"),
                       ("G1", "gravel", "L120", 6.0, "UTC"), ("M1", "old", "L60", 3.0, None)]
        assert lake.execute("SELECT loads, tonnes, model FROM machine_profile WHERE "
                            "machine_id = 'M1'").fetchall() == [(1, 2.5, "L60")]
    finally:
        lake.close()


def test_a_lake_of_the_release_before(shard_a, tmp_path):
    """The export before the lake wrote cycles/customer_id=*/day=*/data_0.parquet only:
    it reads (cycles, no registry), and exporting into it replaces those files, so no
    cycle is there twice."""
    out = tmp_path / "lake"
    out.mkdir()
    for half in (0, 1):         # a partition of that export could hold several files
        shard_a.con.execute(
            f"COPY (SELECT *, strftime(started_at AT TIME ZONE 'UTC', '%Y-%m-%d') AS day "
            f"FROM cycles WHERE seq % 2 = {half}) TO '{tmp_path / str(half)}' (FORMAT "
            "parquet, PARTITION_BY (customer_id, day), FILENAME_PATTERN 'data_{i}')"
        ).fetchall()
        for f in (tmp_path / str(half)).glob("*/*/data_0.parquet"):
            dest = out / "cycles" / f.parent.parent.name / f.parent.name
            dest.mkdir(parents=True, exist_ok=True)
            f.rename(dest / f"data_{half}.parquet")
    assert len(list(out.rglob("data_1.parquet"))) == 6
    con = open_lake(out)
    try:
        assert not summarised(con)          # no summaries: machine_day from the cycles
        assert con.execute("SELECT count(*) FROM cycles").fetchall() == [(640,)]
        assert con.execute("SELECT count(*) FROM machines").fetchall() == [(0,)]
    finally:
        con.close()
    export_lake(shard_a.con, out)
    assert not list(out.rglob("data_*.parquet"))
    assert_lake_same(shard_a.con, out)


def old_day_summaries(out: Path) -> list[Path]:
    """Turn the lake's day summaries into those of the release before: a file per cycles
    partition (customer_id=<c>/day=<d>/<shard>.parquet, the day from the path), listed
    so in the manifest; their files."""
    mpath = next((out / "_manifests").glob("*.json"))
    m = json.loads(mpath.read_text())
    shard = mpath.stem
    entries, made = {}, []
    for k, p in m["tables"]["cycles"]["partitions"].items():
        customer, day = k.split("/")
        (out / "cycle_days" / k).mkdir(parents=True)
        f = out / "cycle_days" / k / f"{shard}.parquet"
        n = duckdb.sql(f"COPY (SELECT * EXCLUDE (day) FROM read_parquet('{out}/_internal/"
                       f"cycle_days/{customer}/{shard}.parquet') WHERE day = DATE '{day[4:]}') TO "
                       f"'{f}' (FORMAT parquet, RETURN_STATS)").fetchall()[0][1]
        entries[k] = {"rows": n, "hash": "1:5", "files": [f.name], "cycles": p["hash"]}
        made.append(f)
    for f in (out / "_internal" / "cycle_days").glob("*/*.parquet"):
        f.unlink()
    m["tables"]["cycle_days"] = {"columns": m["tables"]["cycle_days"]["columns"][1:],
                                 "partitions": entries}
    mpath.write_text(json.dumps(m))
    return made


@pytest.mark.parametrize("dies", [False, True])
def test_day_summaries_of_the_release_before(shard_a, tmp_path, monkeypatch, dies):
    """The release before kept a day-summary file per cycles partition: a lake with them
    reads its cycles instead (no reader's glob sees them), and the next export replaces
    them with a file per customer and removes every one of them, also after an export
    that died replacing them (they are no longer listed then: the sweep removes them)."""
    out = tmp_path / "lake"
    export_lake(shard_a.con, out)
    made = old_day_summaries(out)
    assert len(made) == 6 and all(f.exists() for f in made)
    assert_lake_same(shard_a.con, out, summaries=False, counts=True)
    if dies:
        real = lake_mod._place

        def place(staged, final, shard, *synced):
            if "cycle_days" in final.parts:
                raise OSError("disk gone")
            return real(staged, final, shard, *synced)

        monkeypatch.setattr(lake_mod, "_place", place)
        with pytest.raises(OSError, match="disk gone"):
            export_lake(shard_a.con, out)
        assert all(f.exists() for f in made)
        assert_lake_same(shard_a.con, out, summaries=False, counts=True)
        monkeypatch.setattr(lake_mod, "_place", real)
    s = export_lake(shard_a.con, out)
    assert s.tables["cycle_days"]["written"] == 2 and s.tables["cycles"]["written"] == 0
    assert not any(f.exists() or f.parent.exists() for f in made)
    assert not list((out / "cycle_days").glob("*/*/*"))
    assert_lake_same(shard_a.con, out, summaries=True)
    assert_files_as_listed(shard_a.con, out)


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "collector.cli", *args],
                          capture_output=True, text=True, timeout=120)


def test_the_sql_command_over_the_lake(tmp_path):
    db = tmp_path / "a.duckdb"
    st = Store(db)
    try:
        build(st, SHARD_A, 1)
    finally:
        st.close()
    out = tmp_path / "lake"
    r = cli("export", "--db", str(db), "--out", str(out))
    assert r.returncode == 0, r.stderr
    q = "SELECT * FROM machine_profile ORDER BY machine_id"
    on_db, on_lake = (cli("sql", where, str(p), "--json", q) for where, p in
                      (("--db", db), ("--lake", out)))
    assert on_lake.returncode == 0, on_lake.stderr
    want = [json.loads(x) for x in on_db.stdout.splitlines()]
    got = [json.loads(x) for x in on_lake.stdout.splitlines()]
    assert len(got) == len(want) == 5
    assert [{k: _norm(v) for k, v in r.items()} for r in got] == \
        [{k: _norm(v) for k, v in r.items()} for r in want]
    # a customer sees only its rows; the table format and --max-rows as over a file
    r = cli("sql", "--lake", str(out), "--customer", "gravel", "--csv",
            "SELECT DISTINCT customer_id FROM cycle_facts")
    assert r.returncode == 0 and r.stdout.split() == ["customer_id", "gravel"], r.stderr
    r = cli("sql", "--lake", str(out), "--max-rows", "2", "SELECT * FROM cycles")
    assert r.returncode == 0 and "(2 rows; 638 more rows left out)" in r.stdout, r.stdout
    # bad input: one line, exit 2, the lake untouched
    before = files(out)
    for args, what in ((["--lake", str(tmp_path / "nope")], "no such lake directory"),
                       (["--lake", str(tmp_path)], "not a lake"),
                       (["--lake", str(out), "--cert", str(tmp_path / "x.pem")], "--cert"),
                       (["--lake", str(out), "--db", str(db)], "not allowed with")):
        r = cli("sql", *args, "SELECT 1")
        assert r.returncode == 2 and what in r.stderr, (args, r.stderr)
        assert "Traceback" not in r.stderr
    r = cli("sql", "--lake", str(out), f"COPY cycles TO '{tmp_path / 'x.csv'}'")
    assert r.returncode == 2 and r.stderr.startswith("error: only queries")
    r = cli("sql", "--lake", str(out), f"SELECT * FROM read_text('{db}.commits')")
    assert r.returncode == 2 and "disabled by configuration" in r.stderr
    assert files(out) == before and not (tmp_path / "x.csv").exists()
    # a file that is not Parquet in the lake: a clear error naming it, not a traceback
    bad = out / "cycles" / "customer_id=gravel" / "day=2026-03-28" / "junk.parquet"
    bad.write_text("not parquet")
    r = cli("sql", "--lake", str(out), "SELECT count(*) FROM cycles")
    assert r.returncode == 2 and "junk.parquet" in r.stderr and "Traceback" not in r.stderr
    for sub in ("sql", "export"):
        assert cli(sub, "--help").returncode == 0


def test_a_newer_lake_format_is_refused(shard_a, tmp_path):
    out = tmp_path / "lake"
    export_lake(shard_a.con, out)
    m = out / "_manifests" / f"{shard_of(shard_a.con)}.json"
    doc = json.loads(m.read_text())
    doc["format"] = lake_mod.FORMAT + 1
    m.write_text(json.dumps(doc))
    with pytest.raises(lake_mod.LakeError, match="newer than this release"):
        open_lake(out)
    with pytest.raises(lake_mod.LakeError, match="newer than this release"):
        export_lake(shard_a.con, out)


def test_a_partition_directory_removed_meanwhile(shard_a, tmp_path, monkeypatch):
    """Another collector may remove a partition directory it emptied just as this one
    places a file there: the directory is made again, nothing is lost."""
    import os
    scratch, out = tmp_path / "scratch", tmp_path / "lake"
    export_lake(shard_a.con, scratch)
    for d in scratch.glob("cycles/*/*"):        # the other collector's, emptied
        (out / d.relative_to(scratch)).mkdir(parents=True)
    real, gone = os.replace, []

    def racing(src, dst):
        d = Path(dst).parent
        if not gone and "_staging" not in d.parts and not any(d.iterdir()):
            d.rmdir()                       # the other collector's cleanup, just now
            gone.append(d)
        return real(src, dst)

    monkeypatch.setattr(os, "replace", racing)
    export_lake(shard_a.con, out)
    monkeypatch.setattr(os, "replace", real)
    assert gone
    assert_lake_same(shard_a.con, out, summaries=True)


def test_a_partition_directory_made_meanwhile(shard_a, tmp_path, monkeypatch):
    """A partition the lake has no directory of gets the staged one, renamed whole; if
    another collector makes it meanwhile and places its file there, the files are moved
    in one by one instead, and both collectors' files stay."""
    import os
    out = tmp_path / "lake"
    real, made = os.rename, []
    other = "0123456789ab.parquet"

    def racing(src, dst):
        d = Path(dst)
        if not made and "_staging" in Path(src).parts and d.parent.parent.name == "cycles":
            d.mkdir(parents=True)
            (d / other).write_bytes(b"")     # not Parquet: only to be left alone
            made.append(d)
        return real(src, dst)

    monkeypatch.setattr(os, "rename", racing)
    export_lake(shard_a.con, out)
    monkeypatch.setattr(os, "rename", real)
    assert made and sorted(p.name for p in made[0].iterdir()) == sorted(
        [other, f"{shard_of(shard_a.con)}.parquet"])
    (made[0] / other).unlink()
    assert_lake_same(shard_a.con, out, summaries=True)
    assert_files_as_listed(shard_a.con, out)
    assert not (out / "_staging").exists()


def test_new_partition_directories_follow_the_umask(shard_a, tmp_path):
    """A partition directory renamed into place whole has the mode a directory made
    there has (DuckDB makes its directories 0755 whatever the umask): a lake a group
    shares stays writable by the group."""
    import os
    import stat
    old = os.umask(0o002)
    try:
        export_lake(shard_a.con, tmp_path / "lake")
        (tmp_path / "made").mkdir()
    finally:
        os.umask(old)
    want = stat.S_IMODE((tmp_path / "made").stat().st_mode)
    assert want == 0o775
    dirs = [d for d in (tmp_path / "lake").rglob("*") if d.is_dir()]
    assert len(dirs) > 20
    assert {d.relative_to(tmp_path): stat.S_IMODE(d.stat().st_mode) for d in dirs
            if stat.S_IMODE(d.stat().st_mode) != want} == {}


def test_a_crash_after_replacing_summaries_of_the_same_cycles(shard_a, tmp_path,
                                                              monkeypatch):
    """A zone set that moves no local day replaces a customer's day summaries but not
    its cycles; the export dies right after placing them, and the zone is set back: the
    next export writes the summaries again (their entry went from the manifest before
    they were replaced), so the lake's are those of the zone the registry gives."""
    out = tmp_path / "lake"
    export_lake(shard_a.con, out)
    shard_a.set_machine_tz("A1", "Europe/Oslo")         # Stockholm's offsets, every day
    real = lake_mod._place

    def place(staged, final, shard, *synced):
        names = real(staged, final, shard, *synced)
        if "cycle_days" in final.parts:
            raise OSError("disk gone")
        return names

    monkeypatch.setattr(lake_mod, "_place", place)
    with pytest.raises(OSError, match="disk gone"):
        export_lake(shard_a.con, out)
    monkeypatch.setattr(lake_mod, "_place", real)
    assert_lake_same(shard_a.con, out, summaries=False, counts=True)
    shard_a.set_machine_tz("A1", "Europe/Stockholm")
    s = export_lake(shard_a.con, out)
    assert s.tables["cycle_days"]["written"] == 1 and s.tables["cycles"]["written"] == 0
    zones = duckdb.sql(f"SELECT DISTINCT tz FROM read_parquet('{out}/_internal/"
                       "cycle_days/customer_id=acme/*.parquet') WHERE machine_id = 'A1'").fetchall()
    assert zones == [("Europe/Stockholm",)]
    assert_lake_same(shard_a.con, out, summaries=True)


def test_summaries_without_their_cycles_are_not_read(shard_a, tmp_path):
    """The day summaries are read only where the manifest says they sum the very cycles
    the lake holds: an export stopped between a partition's cycles and its summaries
    (here: a summary of other cycles), an older collector's part without any, and the
    views are those over the cycles; the next export writes the summaries again."""
    out = tmp_path / "lake"
    export_lake(shard_a.con, out)
    mpath = next((out / "_manifests").glob("*.json"))
    good = json.loads(mpath.read_text())
    con = open_lake(out)
    try:
        assert summarised(con)
        assert_same_as_from_cycles(con)
    finally:
        con.close()
    for broken in ("other cycles", "none"):
        m = json.loads(json.dumps(good))
        days = m["tables"]["cycle_days"]["partitions"]
        if broken == "none":
            del m["tables"]["cycle_days"]
        else:
            days[next(iter(days))]["cycles"] = "12345"
        mpath.write_text(json.dumps(m))
        assert_lake_same(shard_a.con, out, summaries=False, why=broken, counts=True)
    s = export_lake(shard_a.con, out)
    assert s.tables["cycle_days"]["written"] == s.tables["cycle_days"]["partitions"]
    assert s.tables["cycles"]["written"] == 0
    assert_lake_same(shard_a.con, out, summaries=True)


def test_counts_without_their_cycles_are_not_read(shard_a, tmp_path):
    """The customers' counts are read only where the manifest says they count the very
    cycles the lake holds: counts of other cycles (an export stopped between a
    customer's cycles and its counts), a customer without them, a cycles partition the
    counts do not know, an older collector's part without any, an entry that is none;
    and then machine_profile is that over the cycles. The next export writes the counts
    again, and only them."""
    out = tmp_path / "lake"
    export_lake(shard_a.con, out)
    mpath = next((out / "_manifests").glob("*.json"))
    good = json.loads(mpath.read_text())
    assert_lake_same(shard_a.con, out, summaries=True, counts=True)
    for broken in ("other cycles", "a customer without", "unknown partition", "none",
                   "not an entry", "a cycles file gone"):
        m = json.loads(json.dumps(good))
        counts = m["tables"]["cycle_dists"]["partitions"]
        first = next(iter(counts))
        if broken == "none":
            del m["tables"]["cycle_dists"]
        elif broken == "a customer without":      # neither listed nor there
            for f in counts.pop(first)["files"]:
                (out / "_internal" / "cycle_dists" / first / f).rename(tmp_path / f)
        elif broken == "unknown partition":
            cycles = m["tables"]["cycles"]["partitions"]
            k = next(k for k in cycles if k.startswith(first + "/"))
            cycles[k.replace("day=", "day=1")] = cycles[k]
        elif broken == "a cycles file gone":    # listed, not there
            cycles = m["tables"]["cycles"]["partitions"]
            k = next(k for k in cycles if k.startswith(first + "/"))
            for f in cycles[k]["files"]:
                (out / "cycles" / k / f).rename(tmp_path / f)
        elif broken == "not an entry":          # as no export writes it: no traceback
            cycles = m["tables"]["cycles"]["partitions"]
            cycles[next(k for k in cycles if k.startswith(first + "/"))] = "garbage"
        else:
            counts[first]["hash"] = "1:2:12345"
        mpath.write_text(json.dumps(m))
        if broken == "a cycles file gone":
            con = open_lake(out)
            try:
                assert not counted(con) and not summarised(con)
                assert_same_as_from_cycles(con)
            finally:
                con.close()
            for f in tmp_path.glob("*.parquet"):
                f.rename(out / "cycles" / k / f.name)
            continue
        assert_lake_same(shard_a.con, out, summaries=None, why=broken, counts=False)
        for f in tmp_path.glob("*.parquet"):
            f.rename(out / "_internal" / "cycle_dists" / first / f.name)
    mpath.write_text(json.dumps(good))
    before = files(out)
    (out / "_internal" / "cycle_dists" / first / next(iter(
        good["tables"]["cycle_dists"]["partitions"][first]["files"]))).unlink()
    assert_lake_same(shard_a.con, out, summaries=True, counts=False, why="file gone")
    s = export_lake(shard_a.con, out)
    assert s.tables["cycle_dists"]["written"] == 1 and s.written() == 1, s.summary()
    assert {k for k, v in files(out).items() if before.get(k) != v} == {
        k for k in before if k.startswith(f"_internal/cycle_dists/{first}/")}
    assert_lake_same(shard_a.con, out, summaries=True, counts=True)
