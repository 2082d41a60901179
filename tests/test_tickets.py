"""Weighbridge reconciliation: the tickets CSV, the import (file and running collector),
matching tickets to truck loads, the ratio and the flag at their edges, old files, and
the target measured end to end on a simulated shift."""

from __future__ import annotations

import datetime as dt
import json
import subprocess
import sys
from pathlib import Path
from zoneinfo import ZoneInfo

import duckdb
import pytest

from collector.store.db import Store
from collector.store.schema import SCHEMA
from collector.usage.tickets import (
    BAND,
    MAX_LAG,
    MIN_TRUCKS,
    OUTLIER,
    TIE,
    Ticket,
    import_rows,
    read_tickets,
)
from shared import wire
from shared.errors import UsageError

PY = sys.executable
T0 = dt.datetime(2026, 3, 2, 8, 0, tzinfo=dt.UTC).timestamp()
HEAD = "ticket_id,customer,weighed_at,net_t,hauler\n"


def iso(t: float, zone: str = "UTC") -> str:
    return dt.datetime.fromtimestamp(t, ZoneInfo(zone)).isoformat()


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "collector.cli", *args], capture_output=True, text=True,
                          timeout=120)


# -- a fleet built by hand: trucks of 4 buckets, a dormant cycle between trucks ----------

class Fleet:
    def __init__(self, path: Path, machines=("m1",), zone: str | None = None) -> None:
        self.st = Store(path)
        self.seq: dict[str, int] = {}
        for m in machines:
            self.st.upsert_machine(wire.Hello(1, "c", m, "L120", 6.0, "t"), T0)
            if zone:
                self.st.set_machine_tz(m, zone)
            self.seq[m] = 0

    def truck(self, machine: str, last_end: float, tonnes: float = 20.0,
              buckets: int = 4) -> float:
        """A truck whose last bucket ends at ``last_end``, a dormant cycle before it."""
        start = last_end - 30 * buckets
        cs = [wire.CycleSummary(self.seq[machine], "dormant", start - 40, start - 1, "da",
                                None, None, 0.1)]
        for i in range(buckets):
            cs.append(wire.CycleSummary(self.seq[machine] + 1 + i, "short_loading",
                                        start + 30 * i, start + 30 * (i + 1), "flbfub", 5.0,
                                        tonnes / buckets, 0.3))
        self.seq[machine] += buckets + 1
        assert set(self.st.insert_cycles([("c", machine, c) for c in cs], T0)) == {"new"}
        return last_end

    def tickets(self, *rows, lo: float = 0.0, hi: float = MAX_LAG, machine=None) -> dict:
        ts = [Ticket(0, "c", tid, at, net, None, machine, lo, hi, "t.csv")
              for tid, at, net in rows]
        return import_rows(self.st.con, ts, T0)

    def q(self, sql: str) -> list[tuple]:
        return self.st.con.execute(sql).fetchall()

    def status(self) -> dict[str, tuple]:
        return {r[0]: r[1:] for r in self.q(
            "SELECT ticket_id, status, machine_id, epoch(last_at) FROM ticket_matches")}


@pytest.fixture
def fleet(tmp_path):
    made = []

    def make(*machines, zone=None):
        f = Fleet(tmp_path / f"f{len(made)}.duckdb", machines or ("m1",), zone)
        made.append(f)
        return f
    yield make
    for f in made:
        try:
            f.st.close()
        except duckdb.Error:          # closed by the test already
            pass


# -- the CSV ----------------------------------------------------------------------------

def test_csv_reads_offsets_zones_bom_and_semicolons(tmp_path):
    f = tmp_path / "t.csv"
    f.write_text("\ufeffTicket_ID, Customer ,weighed_at,NET_T,hauler,machine\n"
                 "A1,c,2026-03-02T09:00:00+01:00,24.36,TRK-1,\n"
                 "A2,c,2026-03-02T08:00:05Z,7.5,,m1\n"
                 "\n"
                 "A3,c,2026-03-02 09:00:10,10,TRK-2,\n", encoding="utf-8")
    got, bad = read_tickets(f, tz="Europe/Stockholm", min_lag=60, max_lag=600)
    assert bad == []
    assert [(t.line, t.ticket_id, t.weighed_at, t.net_t, t.hauler, t.machine) for t in got] == [
        (2, "A1", T0, 24.36, "TRK-1", None), (3, "A2", T0 + 5, 7.5, None, "m1"),
        (5, "A3", T0 + 10, 10.0, "TRK-2", None)]
    assert {(t.min_lag_s, t.max_lag_s) for t in got} == {(60.0, 600.0)}
    # a spreadsheet export in a decimal-comma locale
    f.write_text("ticket_id;customer;weighed_at;net_t\nB1;c;2026-03-02T08:00:00Z;24,36\n")
    got, bad = read_tickets(f)
    assert bad == [] and got[0].net_t == 24.36


def test_bad_rows_are_named_by_line_and_column(tmp_path):
    f = tmp_path / "t.csv"
    f.write_text(HEAD
                 + "A1,c,2026-03-02T08:00:00Z,24.3,\n"         # 2 good
                 + "A2,c,2026-03-02T08:00:00Z,abc,\n"          # 3 not a number
                 + "A3,c,2026-03-02T08:00:00Z,-1,\n"           # 4 not positive
                 + "A4,c,2026-03-02 08:00:00,5,\n"             # 5 no offset, no --tz
                 + "A5,c c,2026-03-02T08:00:00Z,5,\n"          # 6 customer not an id
                 + "A6,c,yesterday,5,\n"                       # 7 not ISO 8601
                 + "A7,c,2026-03-02T08:00:00Z\n"               # 8 too few fields
                 + "A1,c,2026-03-02T08:00:00Z,24.3,\n"         # 9 the same again: fine
                 + "A1,c,2026-03-02T08:00:00Z,24.4,\n"         # 10 same id, other content
                 + "A8,c,2026-03-02T08:00:00Z,nan,\n"          # 11 not finite
                 + "A9,c,1999-12-31T23:00:00Z,5,\n"           # 12 before 2000
                 + "B1,c,2026-03-02T08:00:00Z,inf,\n"          # 13 not finite
                 + "B2,c,2026-03-02T08:00:00Z,400.01,\n"       # 14 above MAX_NET
                 + "B3,c,2026-03-02T08:00:00Z,400,\n")         # 15 at MAX_NET: fine
    got, bad = read_tickets(f)
    assert [t.ticket_id for t in got] == ["A1", "B3"]
    assert [(b.line, b.column) for b in bad] == [
        (3, "net_t"), (4, "net_t"), (5, "weighed_at"), (6, "customer"), (7, "weighed_at"),
        (8, None), (10, "ticket_id"), (11, "net_t"), (12, "weighed_at"), (13, "net_t"),
        (14, "net_t")]
    assert "no UTC offset" in bad[2].why and "line 2 with other content" in bad[6].why
    f.write_text(HEAD + "K1,c,2026-03-02T08:00:00Z,24360,\n")
    assert "kilograms?" in read_tickets(f)[1][0].why
    assert bad[0].text("t.csv") == "t.csv:3: column net_t: 'abc' is not a number of tonnes " \
                                   "(e.g. 24.36)"
    f.write_text("ticket_id,customer,net_t\nA1,c,3\n")
    with pytest.raises(UsageError, match=r"t.csv:1: the header lacks column weighed_at"):
        read_tickets(f)
    f.write_text("")
    with pytest.raises(UsageError, match=r"t.csv:1: empty file"):
        read_tickets(f)
    f.write_bytes(b"ticket_id,customer,weighed_at,net_t\nA1,c,\xff,3\n")
    with pytest.raises(UsageError, match="not UTF-8"):
        read_tickets(f)


def test_local_times_across_daylight_saving(tmp_path):
    """Without an offset, a time is local in --tz: the hour clocks skip does not exist,
    the hour they repeat is ambiguous; both are bad rows, the rest is exact."""
    f = tmp_path / "t.csv"
    f.write_text(HEAD + "A1,c,2026-03-29T01:59:59,5,\n"      # CET, just before the jump
                 + "A2,c,2026-03-29T02:30:00,5,\n"          # does not exist
                 + "A3,c,2026-03-29T03:00:00,5,\n"          # CEST
                 + "A4,c,2026-10-25T02:30:00,5,\n"          # twice that night
                 + "A5,c,2026-10-25T02:30:00+01:00,5,\n")   # with its offset: fine
    got, bad = read_tickets(f, tz="Europe/Stockholm")
    at = {t.ticket_id: t.weighed_at for t in got}
    utc = dt.datetime(2026, 3, 29, 1, 0, tzinfo=dt.UTC).timestamp()
    assert at["A1"] == utc - 1 and at["A3"] == utc
    assert at["A5"] == dt.datetime(2026, 10, 25, 1, 30, tzinfo=dt.UTC).timestamp()
    assert [(b.line, b.column) for b in bad] == [(3, "weighed_at"), (5, "weighed_at")]
    assert "does not exist" in bad[0].why and "ambiguous" in bad[1].why
    with pytest.raises(ValueError, match="unknown time zone"):
        read_tickets(f, tz="Mars/Olympus")


@pytest.mark.parametrize("zone,wall,n", [
    ("America/Vancouver", dt.datetime(2026, 12, 15, 12, 0), 1),
    ("America/Vancouver", dt.datetime(2026, 7, 1, 8, 30, 15, 250000), 1),
    ("Asia/Kolkata", dt.datetime(2026, 3, 1, 23, 59, 59), 1),
    ("Europe/Stockholm", dt.datetime(2026, 3, 29, 2, 30), 0),
    ("Europe/Stockholm", dt.datetime(2026, 10, 25, 2, 30), 2),
    ("America/Goose_Bay", dt.datetime(2006, 10, 28, 23, 30), 2),
    ("Pacific/Apia", dt.datetime(2011, 12, 30, 12, 0), 0)])
def test_local_times_become_instants_by_the_views_rules(tmp_path, zone, wall, n):
    """A local time read in --tz is an instant whose wall time, as the views read it
    (DuckDB's ICU), is the time written: none where the clocks skipped it, two where they
    repeated it (Python's zoneinfo reads the system's tz database, which may be older:
    where a zone's rules changed lately, tickets and views would be an hour apart)."""
    from collector.usage.local_time import IcuZone
    z = IcuZone(zone)
    try:
        got = z.instants(wall)
    finally:
        z.close()
    assert len(got) == n
    for at in got:
        back = duckdb.sql(f"SELECT timezone('{zone}', to_timestamp({at!r}))").fetchall()[0][0]
        assert back == wall, (zone, wall, at)
    f = tmp_path / "t.csv"                                   # and so reads the import
    f.write_text(HEAD + f"A1,c,{wall.isoformat()},5,\n")
    tickets, bad = read_tickets(f, tz=zone)
    assert [t.weighed_at for t in tickets] == (got if n == 1 else [])
    assert len(bad) == (n != 1)


# -- the command: nothing or the rest stored, idempotent, through a collector ---------------

def test_import_command_refuses_bad_files_whole_and_is_idempotent(fleet, tmp_path):
    db = tmp_path / "f0.duckdb"
    fleet().st.close()
    f = tmp_path / "scale.csv"
    good = "".join(f"T{i},c,{iso(T0 + 60 * i)},{20 + i},\n" for i in range(5))
    f.write_text(HEAD + good + "T9,c,2026-03-02T08:00:00Z,x,\n")
    r = cli("tickets", "import", "--db", str(db), str(f))
    assert r.returncode == 2
    assert f"error: {f}:7: column net_t: 'x' is not a number" in r.stderr
    assert "nothing stored" in r.stderr.splitlines()[-1] and "Traceback" not in r.stderr
    assert cli("sql", "--db", str(db), "--csv", "SELECT count(*) FROM tickets"
               ).stdout.split() == ["count_star()", "0"]
    r = cli("tickets", "import", "--db", str(db), "--skip-bad", str(f))
    assert r.returncode == 0, r.stderr
    assert f"refused: {f}:7: column net_t" in r.stderr
    assert "5 tickets stored, 0 already held, 1 refused" in r.stdout
    f.write_text(HEAD + good)
    r = cli("tickets", "import", "--db", str(db), str(f))
    assert r.returncode == 0 and "0 tickets stored, 5 already held" in r.stdout
    # a stored ticket is never changed: other content under its id refuses the file
    f.write_text(HEAD + f"T5,c,{iso(T0)},5,\nT0,c,{iso(T0)},99,\n")
    r = cli("tickets", "import", "--db", str(db), str(f))
    assert r.returncode == 2
    assert f"error: {f}:3: column ticket_id: ticket T0 is stored with other content" in r.stderr
    rows = cli("sql", "--db", str(db), "--csv", "SELECT ticket_id, net_t FROM tickets "
               "ORDER BY 1").stdout.split()[1:]
    assert rows == [f"T{i},{20 + i}.0" for i in range(5)]
    assert "note: customer c" not in r.stderr           # c has a machine
    assert cli("tickets", "import", "--help").returncode == 0
    assert cli("tickets", "--help").returncode == 0
    r = cli("tickets", "import", "--db", str(db), str(tmp_path / "none.csv"))
    assert r.returncode == 2 and "no such file" in r.stderr
    r = cli("tickets", "import", "--db", str(db), "--min-lag", "900", "--max-lag", "600",
            str(f))
    assert r.returncode == 2 and "min lag" in r.stderr


def test_import_through_a_running_collector(tmp_path, procs):
    from tests.fleet import free_port
    db = tmp_path / "f.duckdb"
    st = Store(db)
    st.upsert_machine(wire.Hello(1, "c", "m1", "L120", 6.0, "t"), T0)
    st.close()
    procs.collector(db, free_port())
    f = tmp_path / "scale.csv"
    f.write_text(HEAD + "".join(f"T{i},c,{iso(T0 + 60 * i)},{20 + i},H{i}\n" for i in range(3))
                 + "T0,c,2026-03-02T08:00:00Z,21,\n")
    r = cli("tickets", "import", "--db", str(db), str(f))
    assert r.returncode == 2 and f"{f}:5: column ticket_id" in r.stderr   # checked here
    f.write_text(HEAD + "".join(f"T{i},c,{iso(T0 + 60 * i)},{20 + i},H{i}\n" for i in range(3))
                 + f"U1,other,{iso(T0)},3,\n")
    r = cli("tickets", "import", "--db", str(db), "--max-lag", "900", str(f))
    assert r.returncode == 0, r.stderr
    assert "4 tickets stored" in r.stdout and "note: customer other has no machine" in r.stderr
    r = cli("tickets", "import", "--db", str(db), str(f))
    assert "0 tickets stored, 4 already held" in r.stdout
    r = cli("sql", "--db", str(db), "--json", "SELECT ticket_id, hauler, max_lag_s, status "
            "FROM ticket_matches ORDER BY 1")
    assert r.returncode == 0, r.stderr
    got = r.stdout.splitlines()
    assert [json.loads(x) for x in got][0] == {"ticket_id": "T0", "hauler": "H0",
                                               "max_lag_s": 900.0, "status": "no_truck"}
    # the collector checks what it is sent, whoever sends it
    from collector.query.remote import ask_admin
    with pytest.raises(UsageError, match="net tonnes"):
        ask_admin(str(db), {"op": "import_tickets", "rows": [
            ["c", "X1", T0, -5.0, None, None, 0.0, 60.0, "x"]]}, 10)
    with pytest.raises(UsageError, match="not an id"):
        ask_admin(str(db), {"op": "import_tickets", "rows": [
            ["c/x", "X1", T0, 5.0, None, None, 0.0, 60.0, "x"]]}, 10)


# -- matching ---------------------------------------------------------------------------

def test_window_edges_from_both_sides(fleet):
    """A ticket matches a truck whose last bucket ended min_lag..max_lag before it; a
    second later or earlier it does not."""
    f = fleet()
    end = f.truck("m1", T0)
    f.tickets(("in_lo", end + 120, 20), ("out_lo", end + 119.9, 20), lo=120, hi=600)
    g = fleet()
    g.truck("m1", T0)
    g.tickets(("in_hi", end + 600, 20), lo=120, hi=600)
    h = fleet()
    h.truck("m1", T0)
    h.tickets(("out_hi", end + 600.1, 20), ("before", end - 10, 20), lo=120, hi=600)
    assert f.status()["in_lo"][0] == "matched"
    assert f.status()["out_lo"][0] == "no_truck"
    assert g.status()["in_hi"] == ("matched", "m1", end)
    assert h.status() == {"out_hi": ("no_truck", None, None), "before": ("no_truck", None, None)}
    assert h.q("SELECT ticket_id, note FROM unmatched_tickets ORDER BY 1") == [
        ("before", "no truck of the customer ended within the window"),
        ("out_hi", "no truck of the customer ended within the window")]
    assert h.q("SELECT machine_id, epoch(last_at) FROM unmatched_trucks") == [("m1", end)]
    assert f.q("SELECT lag_s, estimated_t, ratio FROM ticket_matches WHERE status = "
               "'matched'") == [(120.0, 20.0, 1.0)]


def test_closest_truck_before_and_one_ticket_per_truck(fleet):
    f = fleet()
    f.truck("m1", T0 - 86400)          # long before the tickets: not theirs to list
    a = f.truck("m1", T0)
    b = f.truck("m1", T0 + 200)
    c = f.truck("m1", T0 + 400)
    f.tickets(("ta", a + 150, 20), ("tb", b + 150, 21), ("tb2", b + 180, 22), ("tc", c + 30, 19))
    s = f.status()
    assert s["ta"] == ("matched", "m1", a) and s["tb"] == ("matched", "m1", b)
    assert s["tb2"][0] == "truck_taken" and s["tc"] == ("matched", "m1", c)
    n = f.q(f"SELECT truck FROM truck_loads WHERE epoch(last_at) = {b}")[0][0]
    assert f.q("SELECT note FROM unmatched_tickets") == [
        (f"truck {n} of m1 went to a ticket weighed earlier",)]
    assert f.q("SELECT count(*) FROM unmatched_trucks") == [(0,)]


def test_two_loaders_finishing_together_are_ambiguous(fleet):
    """Two machines of the customer end trucks less than TIE seconds apart: which one the
    ticket weighed is not known (unless the ticket names the loader); TIE apart or more,
    the later one (closest before the ticket) is matched."""
    f = fleet("m1", "m2")
    a = f.truck("m1", T0)
    f.truck("m2", T0 + TIE - 1)
    f.truck("m1", T0 + 1000)
    b = f.truck("m2", T0 + 1000 + TIE + 1)
    f.tickets(("near", T0 + 300, 20), ("apart", T0 + 1300, 20))
    s = f.status()
    assert s["near"][0] == "ambiguous" and s["apart"] == ("matched", "m2", b)
    assert f.q("SELECT note FROM ticket_matches WHERE ticket_id = 'near'") == [
        ("trucks of m2 and m1 ended 44.0 s apart",)]
    f.tickets(("named", T0 + 301, 20), machine="m1")         # the scale knows the loader
    assert f.status()["named"] == ("matched", "m1", a)
    f.truck("m1", T0 + 2000)
    c = f.truck("m2", T0 + 2000 + TIE)                        # exactly TIE apart
    f.tickets(("tie", T0 + 2300, 20))
    assert f.status()["tie"] == ("matched", "m2", c)


# -- the ratio and the flag ---------------------------------------------------------------

def _shift(f: Fleet, ratios: list[float], machine: str = "m1", start: float = T0,
           tonnes: float = 20.0, prefix: str = "k") -> None:
    for i, r in enumerate(ratios):
        end = f.truck(machine, start + 300 * i, tonnes)
        f.tickets((f"{prefix}{machine}-{i}", end + 100, tonnes * r))


def _day(f: Fleet, machine: str = "m1"):
    return f.q("SELECT trucks, matched, outliers, used, ratio, reconciled_t, flag FROM "
               f"machine_reconciliation WHERE machine_id = '{machine}'")


@pytest.mark.parametrize("sign", [1, -1])
def test_flag_band_from_both_sides(fleet, sign):
    above = fleet()
    _shift(above, [1 + sign * (BAND + 0.001)] * MIN_TRUCKS)
    below = fleet()
    _shift(below, [1 + sign * (BAND - 0.001)] * MIN_TRUCKS)
    assert _day(above)[0][-1] is True and _day(below)[0][-1] is False
    r = _day(above)[0]
    assert r[4] == pytest.approx(1 + sign * (BAND + 0.001))
    assert r[5] == pytest.approx(MIN_TRUCKS * 20 * (1 + sign * (BAND + 0.001)))
    # the rolling ratio: flagged from its MIN_TRUCKS-th truck on, never before
    d = above.q("SELECT n, flag FROM machine_drift ORDER BY weighed_at")
    assert [x[1] for x in d] == [False] * (MIN_TRUCKS - 1) + [True]
    assert not any(x[1] for x in below.q("SELECT n, flag FROM machine_drift"))


def test_rolling_ratio_follows_a_step_over_its_window(fleet):
    """machine_drift: the ratio over the last DRIFT_WINDOW matched trucks, so a model
    that drifts mid-shift shows fully DRIFT_WINDOW trucks later, half-way at half."""
    from collector.usage.tickets import DRIFT_WINDOW
    f = fleet()
    _shift(f, [1.0] * DRIFT_WINDOW + [1.10] * DRIFT_WINDOW)
    d = f.q("SELECT n, ratio, flag FROM machine_drift ORDER BY weighed_at")
    assert [x[0] for x in d] == list(range(1, DRIFT_WINDOW + 1)) + [DRIFT_WINDOW] * DRIFT_WINDOW
    assert d[DRIFT_WINDOW - 1][1:] == (pytest.approx(1.0), False)
    assert d[DRIFT_WINDOW + DRIFT_WINDOW // 2 - 1][1] == pytest.approx(1.05)
    assert d[-1][1:] == (pytest.approx(1.10), True)
    assert d[DRIFT_WINDOW + 6][2] is True and d[DRIFT_WINDOW + 4][2] is False   # 1.035, 1.025


def test_flag_needs_min_trucks(fleet):
    few = fleet()
    _shift(few, [1.10] * (MIN_TRUCKS - 1))
    enough = fleet()
    _shift(enough, [1.10] * MIN_TRUCKS)
    assert _day(few)[0][-1] is False and _day(enough)[0][-1] is True
    # an outlier is matched but not used: it does not make up the MIN_TRUCKS
    odd = fleet()
    _shift(odd, [1.10] * (MIN_TRUCKS - 1) + [1.60])
    assert _day(odd)[0] == (MIN_TRUCKS, MIN_TRUCKS, 1, MIN_TRUCKS - 1, pytest.approx(1.10),
                            pytest.approx(MIN_TRUCKS * 22.0), False)   # every truck x ratio


def test_outliers_are_judged_against_their_own_days_median(fleet):
    """The median an outlier is measured from is the machine's of that day: a day whose
    model read 40% low after one that read right has no outliers on either."""
    f = fleet()
    _shift(f, [1.0] * 10, start=T0 + 3600)
    _shift(f, [1.40] * 11, start=T0 + 86400 + 3600, prefix="j")
    rows = f.q("SELECT day, matched, outliers, ratio FROM machine_reconciliation ORDER BY day")
    assert [r[1:] for r in rows] == [(10, 0, pytest.approx(1.0)), (11, 0, pytest.approx(1.4))]


def test_outliers_leave_the_ratio(fleet):
    """A truck whose ratio is more than OUTLIER from the machine's median of the day (a
    split truck, a wrong match) is listed, not used; one just inside is used."""
    f = fleet()
    _shift(f, [1.0] * 10 + [1 + OUTLIER + 0.01])
    g = fleet()
    _shift(g, [1.0] * 10 + [1 + OUTLIER - 0.01])
    assert _day(f)[0][:5] == (11, 11, 1, 10, pytest.approx(1.0))
    assert _day(g)[0][:4] == (11, 11, 0, 11)
    assert _day(g)[0][4] == pytest.approx((10 + 1 + OUTLIER - 0.01) / 11)
    assert f.q("SELECT count(*) FROM ticket_matches WHERE outlier") == [(1,)]


def test_reconciliation_counts_local_days(fleet):
    """Trucks count on the machine's local day of their first bucket: 23:50 and 00:10 in
    Stockholm are two days, though both are on one UTC day."""
    f = fleet(zone="Europe/Stockholm")
    night = dt.datetime(2026, 3, 2, 23, 50, tzinfo=ZoneInfo("Europe/Stockholm")).timestamp()
    f.tickets(("a", f.truck("m1", night) + 60, 22))
    f.tickets(("b", f.truck("m1", night + 20 * 60 + 120) + 60, 18))
    assert f.q("SELECT day, trucks, ratio FROM machine_reconciliation ORDER BY day") == [
        (dt.date(2026, 3, 2), 1, pytest.approx(1.1)), (dt.date(2026, 3, 3), 1, pytest.approx(0.9))]
    assert f.q("SELECT DISTINCT day FROM ticket_matches ORDER BY 1") == [
        (dt.date(2026, 3, 2),), (dt.date(2026, 3, 3),)]


# -- old files, tenants, report and match --------------------------------------------------

def test_an_old_file_without_tickets_reads(tmp_path):
    """A file of a release before tickets, opened read-only: the views read as empty;
    the first import (with no collector running) adds the table."""
    db = tmp_path / "old.duckdb"
    con = duckdb.connect(str(db))
    old = SCHEMA.split("CREATE TABLE IF NOT EXISTS tickets")[0] + "CREATE TABLE IF NOT " \
        "EXISTS presence" + SCHEMA.split("CREATE TABLE IF NOT EXISTS presence")[1]
    con.execute(old)
    con.execute("ALTER TABLE cycles DROP COLUMN load_sd")   # nor the load's uncertainty
    con.execute("INSERT INTO cycles VALUES ('c', 'm1', 1, 'short_loading', "
                "to_timestamp(1.77e9), to_timestamp(1.77e9 + 30), 'flbfub', 5, 4, 0.2, 0, "
                "NULL, now())")
    con.close()
    for v in ("ticket_matches", "machine_reconciliation", "machine_drift", "unmatched_trucks",
              "unmatched_tickets"):
        r = cli("sql", "--db", str(db), "--csv", f"SELECT count(*) FROM {v}")
        assert r.returncode == 0 and r.stdout.split()[1] == "0", (v, r.stderr)
    con = duckdb.connect(str(db), read_only=True)
    assert "tickets" not in {x[0] for x in con.execute("SHOW TABLES").fetchall()}
    con.close()
    f = tmp_path / "t.csv"
    f.write_text(HEAD + f"T1,c,{iso(1.77e9 + 100)},4.4,\n")
    assert cli("tickets", "import", "--db", str(db), str(f)).returncode == 0
    r = cli("sql", "--db", str(db), "--csv", "SELECT status, ratio FROM ticket_matches")
    assert r.stdout.split()[1] == "matched,1.1"


def test_tenant_sees_its_own_tickets(fleet, tmp_path):
    f = fleet()
    _shift(f, [1.0] * 3)
    f.st.con.execute("INSERT INTO tickets VALUES ('other', 'Z1', now(), 5, NULL, NULL, 0, 60, "
                     "'x', now())")
    f.st.close()
    db = tmp_path / "f0.duckdb"
    r = cli("sql", "--db", str(db), "--customer", "c", "--csv",
            "SELECT count(*) AS n, count(DISTINCT customer_id) AS c FROM ticket_matches")
    assert r.returncode == 0 and r.stdout.split()[1] == "3,1", r.stderr
    r = cli("sql", "--db", str(db), "--customer", "other", "--csv",
            "SELECT ticket_id, status FROM ticket_matches")
    assert r.stdout.split()[1:] == ["Z1,no_truck"]


def test_report_and_match_show_the_drift(fleet, tmp_path):
    import re

    from collector.publish.report import build_report
    from collector.publish.report_charts import RECON_COLS
    from collector.publish.report_html import _fmt
    from collector.query.run import run_sql
    f = fleet("m1", "m2")
    _shift(f, [0.92] * (MIN_TRUCKS + 2), "m1")
    _shift(f, [1.0] * (MIN_TRUCKS + 2), "m2", start=T0 + 150)
    f.st.close()
    db = tmp_path / "f0.duckdb"
    page = build_report(lambda q: run_sql(str(db), q), "c", tmp_path / "rep").read_text()
    assert "Weighbridge reconciliation" in page and page.count("<svg") == 5
    cells = re.findall(r'data-view="machine_reconciliation" data-machine="([^"]+)" '
                       r'data-day="([^"]+)" data-col="(\w+)">([^<]*)<', page)
    assert len(cells) == 2 * len(RECON_COLS)
    spec = {c: s for c, _, s in RECON_COLS}
    for m, day, col, shown in cells:
        v = run_sql(str(db), f"SELECT {col} FROM machine_reconciliation WHERE machine_id = "
                             f"'{m}' AND day = DATE '{day}'").rows[0][0]
        assert shown == _fmt(v, spec[col])
    assert page.count("<b>recalibrate</b>") == 1
    r = cli("match", "--db", str(db), "--customer", "c")
    assert r.returncode == 0, r.stderr
    m1, m2 = r.stdout.split("\nm2:")
    assert "tickets -8.0% against the load estimate over its last 20 matched trucks, beyond " \
           "+-3%: RECALIBRATE" in m1
    assert "tickets +0.0%" in m2 and "within +-3%" in m2 and "RECALIBRATE" not in m2


# -- the target, end to end ---------------------------------------------------------------

def test_drifted_machine_flagged_within_a_shift_and_reconciled(tmp_path):
    """Two calibrated loaders at one site for an 8-hour shift, one with its load model 8%
    high, tickets with 1% scale noise and without the loader's name, through real
    agents, a real collector and `tickets import`: the drifted one is flagged within the
    shift and its reconciled tonnage is within 1.5% of the truth; the calibrated one is
    never flagged."""
    from tools.reconcile_eval import evaluate, targets
    res = evaluate(tmp_path / "rec")
    assert all(targets(res).values()), res
    ok, drifted = res["machines"]["L120-OK"], res["machines"]["L120-DRIFT"]
    assert drifted["first_flag_h"] < 4 and drifted["ratio"] == pytest.approx(1 / 1.08, abs=0.02)
    assert abs(ok["ratio"] - 1) < BAND and abs(ok["reconciled_err"]) < 0.015
    assert abs(drifted["estimate_err"]) > 0.05      # what the flag is for
    assert "0 tickets stored" in res["again"]
    # nothing silently dropped: every ticket has a status, every truck a match or a listing
    assert sum(res["status"].values()) == sum(m["trucks_true"] for m in res["machines"].values())


def test_simulate_writes_tickets_a_user_can_import(tmp_path):
    """loader-agent simulate --tickets: one ticket per true truck, the true tonnes with
    1% noise, weighed the drive plus queueing after the last bucket; --load-bias scales
    the load model."""
    import tomllib

    from agent.simulate.tickets import SLACK, TRANSIT, true_trucks
    from shared.profile import parse_profile
    args = ["--out", str(tmp_path), "--duration", "1800", "--seed", "5", "--tickets", "acme",
            "--start-time", "2026-03-02T06:00:00+01:00"]
    r = subprocess.run([PY, "-m", "agent.cli.main", "simulate", *args, "--load-bias", "0.08"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    got, bad = read_tickets(tmp_path / "log.tickets.csv")
    truth = [json.loads(x) for x in (tmp_path / "log.truth.jsonl").read_text().splitlines()]
    trucks = true_trucks(truth)
    assert bad == [] and len(got) == len(trucks) >= 5
    t0 = dt.datetime(2026, 3, 2, 5, 0, tzinfo=dt.UTC).timestamp()
    by_time = sorted(got, key=lambda t: t.weighed_at)
    for t, tr in zip(by_time, trucks, strict=True):
        assert abs(t.net_t / tr["tonnes"] - 1) < 0.04
        assert TRANSIT - 11 <= t.weighed_at - (t0 + tr["last"]) <= TRANSIT + SLACK + 11
    drifted = parse_profile(tomllib.loads((tmp_path / "log.profile.toml").read_text()))
    r = subprocess.run([PY, "-m", "agent.cli.main", "simulate", *args[:-4]],
                       capture_output=True, text=True, timeout=120)
    plain = parse_profile(tomllib.loads((tmp_path / "log.profile.toml").read_text()))
    for p in (100.0, 180.0):
        assert drifted.load_model.load(p) == pytest.approx(1.08 * plain.load_model.load(p))
