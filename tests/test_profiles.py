"""Usage profiles (views) and configuration matching on simulated fleets of distinct use."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from agent.delivery.service import to_summary
from agent.identifier import identify
from agent.simulate.generate import Scenario, simulate
from collector.store.db import Store
from collector.usage.match import load_catalog, match
from shared import wire
from tests.conftest import profile_of, samples_of

FLEET = {   # customer -> (operator, material, mission)
    "quarry": ("experienced", "shot_rock", "short"),     # short-cycle truck loading
    "pit": ("intermediate", "gravel", "long"),           # load & carry
    "yard": ("intermediate", "gravel", "rehandle"),      # re-handling with much idling
}


@pytest.fixture(scope="module")
def fleet_db(tmp_path_factory):
    path = tmp_path_factory.mktemp("prof") / "fleet.duckdb"
    st = Store(path)
    # 08:00 UTC three days ago: the simulated hour stays within one day (a day's hours
    # without operating reports are its first-to-last cycle span)
    t0 = (time.time() // 86400 - 3) * 86400 + 8 * 3600
    expected = {}
    st.begin()
    for k, (cust, (op, mat, mission)) in enumerate(FLEET.items()):
        for j in range(2):
            mid = f"{cust}-{j}"
            sim = simulate(Scenario(mid, op, mat, mission, duration=3600, seed=10 * k + j,
                                    machine_id=mid, operator_id=f"{cust}-op{j}"))
            prof = profile_of(sim)
            cycles = identify(samples_of(sim), prof)
            st.upsert_machine(wire.Hello(1, cust, mid, prof.model, prof.max_load, "t"), t0)
            st.insert_cycles([(cust, mid, to_summary(c, i, t0)) for i, c in enumerate(cycles)],
                             time.time())
            expected[mid] = cycles
    st.commit()
    st.close()
    return path, expected


@pytest.fixture
def store(fleet_db):
    path, expected = fleet_db
    st = Store(path)
    yield st, expected
    st.close()


def test_machine_profile_matches_the_cycles(store):
    st, expected = store
    for mid, cycles in expected.items():
        row = st.con.execute("SELECT operating_h, short_loading_h + long_loading_h + "
                             "cleaning_h + dormant_h + unspecified_h, loads, tonnes, "
                             "idle_share FROM machine_profile WHERE machine_id = ?",
                             [mid]).fetchone()
        span = (cycles[-1].end - cycles[0].start) / 3600
        assert row[0] == pytest.approx(span, rel=1e-6)
        assert row[1] == pytest.approx(row[0], rel=1e-6)        # the hours add up
        assert row[2] == sum(c.kind.endswith("loading") for c in cycles)
        assert row[3] == pytest.approx(sum(c.load or 0 for c in cycles), abs=1e-6)
        dormant = sum(c.end - c.start for c in cycles if c.kind == "dormant") / 3600
        assert row[4] == pytest.approx(dormant / span, rel=1e-6)


def test_other_views(store):
    st, _ = store
    n = st.con.execute("SELECT count(*) FROM cycles").fetchone()[0]
    assert st.con.execute("SELECT count(*) FROM cycle_facts").fetchone()[0] == n
    assert st.con.execute("SELECT count(*) FROM customer_profile").fetchone()[0] == 3
    assert st.con.execute("SELECT count(*) FROM operator_profile").fetchone()[0] == 6
    hist = st.con.execute("SELECT sum(cycles) FROM r_histogram").fetchone()[0]
    assert hist == st.con.execute("SELECT count(*) FROM cycles WHERE kind LIKE '%loading'"
                                  ).fetchone()[0]


def test_distinct_usage_gets_distinct_recommendations(store):
    st, _ = store
    _, recs = match(st.query, load_catalog())
    by = {}
    for r in recs:
        by.setdefault(r.customer_id, set()).add(r.option.id)
    assert {"lockup_converter", "ride_control"} <= by["pit"]
    assert "auto_shutdown" in by["yard"]
    assert "tyres_l5_rock" in by["quarry"] and "cooling_heavy" in by["quarry"]
    assert "eco_mode" in by["yard"] and "eco_mode" not in by["quarry"]
    assert "auto_shutdown" not in by["pit"] | by["quarry"]
    assert "lockup_converter" not in by["quarry"] | by["yard"]
    lock = next(r for r in recs if r.option.id == "lockup_converter")
    assert "median carry" in lock.explanation() and "Lock-up torque converter" in \
        lock.explanation()
    view = st.con.execute("SELECT machine_id, option_id FROM recommendations").fetchall()
    assert sorted(view) == sorted((r.machine_id, r.option.id) for r in recs)


def test_match_command(fleet_db, tmp_path):
    import json
    import subprocess
    import sys
    path, _ = fleet_db
    r = subprocess.run([sys.executable, "-m", "collector.cli", "match", "--db", str(path),
                        "--customer", "pit"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "pit-0:" in r.stdout and "1. long loading" in r.stdout
    assert "Lock-up torque converter" in r.stdout
    j = subprocess.run([sys.executable, "-m", "collector.cli", "match", "--db", str(path),
                        "--customer", "yard", "--json"], capture_output=True, text=True,
                       timeout=60)
    recs = [json.loads(x) for x in j.stdout.splitlines()]
    assert {x["option_id"] for x in recs} >= {"auto_shutdown", "eco_mode"}
    bad = tmp_path / "cat.toml"
    bad.write_text('[[option]]\nid = "x"\nname = "X"\nconditions = [{ figure = "colour", '
                   'op = ">=", value = 1, label = "c" }]\n')
    r = subprocess.run([sys.executable, "-m", "collector.cli", "match", "--db", str(path),
                        "--customer", "pit", "--catalog", str(bad)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "unknown figure 'colour'" in r.stderr
    r = subprocess.run([sys.executable, "-m", "collector.cli", "match", "--db", str(path),
                        "--customer", "nobody"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no cycles of customer 'nobody'" in r.stderr


#: s: the hand-built cycles' time origin (a whole second: their gaps are exact)
T0 = 1_780_000_000


def _cycle(seq, kind, start, end, load=None, distance=3.0):
    """A cycle of customer c, ``start`` and ``end`` in s after T0."""
    return wire.CycleSummary(seq, kind, T0 + start, T0 + end, "flbfub", distance, load, 0.1)


def _hand_built(tmp_path, cycles: dict) -> Store:
    """A Store holding ``cycles`` (machine -> its cycles) of customer c."""
    st = Store(tmp_path / "f.duckdb")
    for m in cycles:
        st.upsert_machine(wire.Hello(1, "c", m, "L120", 6.0, "t"), T0)
    st.insert_cycles([("c", m, x) for m, xs in cycles.items() for x in xs], T0)
    return st


def test_truck_loads(tmp_path):
    """A truck is a run of short loading cycles of one machine (in seq order) that ends
    at any other cycle or at a pause of more than TRUCK_GAP s between two of them; the
    truck number counts every such break, so it skips one where other work itself ends
    after a long pause. Hand-built cycles, every row computed by hand."""
    from collector.usage.views import TRUCK_GAP
    assert TRUCK_GAP == 30
    t0 = T0
    c = _cycle
    m1 = [c(0, "short_loading", 0, 30, 5.0),
          c(1, "short_loading", 60, 90, 5.5),        # 30 s after: the same truck
          c(2, "short_loading", 119.5, 149.5, 6.0),  # 29.5 s: the same truck
          c(3, "short_loading", 180, 210, 4.0),      # 30.5 s: the next truck (2)
          c(4, "short_loading", 215, 245, 4.5),
          c(5, "dormant", 250, 400),                 # other work ends truck 2 ...
          c(6, "short_loading", 405, 435, 3.0),      # ... truck 3, one bucket
          c(7, "cleaning", 500, 560),                # 65 s after: a break (4) ...
          c(8, "short_loading", 565, 595, 2.0)]      # ... and the cleaning another: 5
    m2 = [c(0, "short_loading", 10, 40, 5.0),        # in between m1's, its own truck
          c(1, "short_loading", 70, 100, 5.0)]
    st = _hand_built(tmp_path, {"m1": m1, "m2": m2})
    try:
        rows = st.con.execute(
            f"SELECT machine_id, truck, epoch(first_at) - {t0}, epoch(last_at) - {t0}, "
            "buckets, tonnes, bucket_sd, loading_min FROM truck_loads "
            "WHERE customer_id = 'c' ORDER BY machine_id, truck").fetchall()
    finally:
        st.close()
    approx = pytest.approx
    assert rows == [
        ("m1", 1, 0.0, 149.5, 3, 16.5, approx(0.5), approx(149.5 / 60)),
        ("m1", 2, 180.0, 245.0, 2, 8.5, approx(0.125 ** 0.5), approx(65 / 60)),
        ("m1", 3, 405.0, 435.0, 1, 3.0, None, 0.5),
        ("m1", 5, 565.0, 595.0, 1, 2.0, None, 0.5),
        ("m2", 1, 10.0, 100.0, 2, 10.0, 0.0, 1.5)]


def test_r_histogram(tmp_path):
    """Loaded distance in 5 m bins per machine, each bin from its lower edge: the loading
    cycles with a distance only. Hand-built cycles, every bin computed by hand."""
    c = _cycle
    m1 = [c(0, "short_loading", 0, 30, 5.0, 0.0),
          c(1, "short_loading", 40, 70, 5.0, 4.999),      # still the first bin
          c(2, "short_loading", 80, 110, 5.0, 5.0),       # on an edge: the next bin
          c(3, "short_loading", 120, 150, 5.0, 12.5),
          c(4, "long_loading", 160, 250, 5.0, 85.0),
          c(5, "long_loading", 260, 350, 5.0, 89.9),
          c(6, "short_loading", 360, 390, 5.0, None),     # no distance: not counted
          c(7, "cleaning", 400, 460, None, 7.0),          # not loading: not counted
          c(8, "dormant", 470, 560, None, 0.0)]
    m2 = [c(0, "long_loading", 0, 90, 4.0, 85.0)]
    st = _hand_built(tmp_path, {"m1": m1, "m2": m2})
    try:
        rows = st.con.execute("SELECT customer_id, machine_id, r_from_m, cycles "
                              "FROM r_histogram").fetchall()
    finally:
        st.close()
    assert rows == [("c", "m1", 0.0, 2), ("c", "m1", 5.0, 1), ("c", "m1", 10.0, 1),
                    ("c", "m1", 85.0, 2), ("c", "m2", 85.0, 1)]


def test_truck_loads_of_the_simulated_quarry(store):
    """The quarry loads trucks of 3-6 buckets between pauses (the simulator's trucks)."""
    st, _ = store
    rows = st.con.execute("SELECT buckets, tonnes, loading_min FROM truck_loads "
                          "WHERE customer_id = 'quarry'").fetchall()
    assert len(rows) >= 10
    buckets = sorted(r[0] for r in rows)
    assert 3 <= buckets[len(buckets) // 2] <= 6           # median truck: 3-6 buckets
    assert all(r[1] > 0 and r[2] > 0 for r in rows)
    total = st.con.execute("SELECT sum(buckets) FROM truck_loads").fetchone()[0]
    assert total == st.con.execute("SELECT count(*) FROM cycles WHERE kind = 'short_loading'"
                                   ).fetchone()[0]


def test_report_numbers_trace_to_the_views(fleet_db, tmp_path):
    import re

    from collector.publish.report import MACHINE_COLS, OPERATOR_COLS, build_report
    from collector.publish.report_html import _fmt
    from collector.query.run import run_sql
    path, _ = fleet_db
    out = build_report(lambda q: run_sql(str(path), q), "pit", tmp_path)
    page = out.read_text()
    assert page.count("<svg") == 4        # the charts, the histograms two side by side
    assert "Lock-up torque converter" in page
    cells = re.findall(r'data-view="(\w+)" data-key="([^"]+)" data-col="(\w+)">([^<]*)</td>',
                       page)
    assert len(cells) >= 2 * len(MACHINE_COLS) + 2 * len(OPERATOR_COLS)
    specs = {c: f for c, _, f in MACHINE_COLS + OPERATOR_COLS}
    specs.update({"machines": "d", "operating_h": ".1f", "tonnes": ".1f", "tonnes_per_h": ".1f",
                  "tonnes_per_l": ".1f", "idle_share": ".0%"})
    keycol = {"machine_profile": "machine_id", "operator_profile": "operator",
              "customer_profile": "customer_id"}
    for view, key, col, shown in cells:
        v = run_sql(str(path), f"SELECT {col} FROM {view} WHERE {keycol[view]} = '{key}'")
        assert shown == _fmt(v.rows[0][0], specs[col]), (view, key, col)


def test_representative_cycle_is_the_medoid(fleet_db):
    import numpy as np

    from collector.query.run import run_sql
    from collector.usage.representative import representative
    path, expected = fleet_db
    r = representative(lambda q: run_sql(str(path), q), "pit", "long_loading")
    rows = run_sql(str(path), "SELECT duration_s, distance, load FROM cycle_facts WHERE "
                              "customer_id = 'pit' AND kind = 'long_loading'").rows
    x = np.array(rows, dtype=float)
    med = np.median(x, axis=0)
    chosen = np.array([r["duration_s"], r["distance"], r["load"]])
    # the medoid lies near the middle of every figure's distribution
    for j in range(3):
        lo, hi = np.percentile(x[:, j], [20, 80])
        assert lo <= chosen[j] <= hi, (j, chosen[j], med[j])
    # a kind the customer has none of: the error names the kinds it has
    with pytest.raises(ValueError, match=r"no long cycles of customer 'pit'; its cycles' "
                                         r"kinds: cleaning \(\d+\), .*long_loading \(\d+\)"):
        representative(lambda q: run_sql(str(path), q), "pit", "long")
    with pytest.raises(ValueError, match="customer 'nobody' has no cycles"):
        representative(lambda q: run_sql(str(path), q), "nobody", "long")


def test_aemp_counters_are_cumulative(tmp_path):
    """A late cycle arriving after a snapshot raises the counters, never lowers them."""
    import json

    from collector.publish.aemp import snapshot
    from collector.query.run import run_sql
    st = Store(tmp_path / "a.duckdb")
    t0 = 1765000000.0
    st.upsert_machine(wire.Hello(1, "c", "m1", "L120", 6.0, "t"), t0)

    def cyc(seq, start, kind="short_loading", load=5.0):
        return ("c", "m1", wire.CycleSummary(seq, kind, start, start + 30, "flbfub", 2.0,
                                             load if kind.endswith("loading") else None, 0.1))
    st.insert_cycles([cyc(i, t0 + 40 * i) for i in range(10)], t0)
    st.close()
    first = snapshot(lambda q: run_sql(str(tmp_path / "a.duckdb"), q), "http://h")
    st = Store(tmp_path / "a.duckdb")
    st.insert_cycles([cyc(3, t0 + 40 * 3), cyc(50, t0 - 3600, load=4.0),   # a duplicate, a
                      cyc(51, t0 - 1800, "dormant")], t0 + 999)             # late pair
    st.close()
    second = snapshot(lambda q: run_sql(str(tmp_path / "a.duckdb"), q), "http://h")
    a, b = first[0]["Fleet"]["Equipment"][0], second[0]["Fleet"]["Equipment"][0]
    for key, field in (("CumulativeOperatingHours", "Hour"), ("FuelUsed", "FuelConsumed"),
                        ("CumulativeLoadCount", "Count"),
                       ("CumulativePayloadTotals", "Payload")):
        assert b[key][field] >= a[key][field], key
    assert b["CumulativeLoadCount"]["Count"] == 11
    assert b["CumulativePayloadTotals"]["Payload"] == 54000.0      # kg
    assert first[0]["Fleet"]["Links"] == [{"rel": "self", "href": "http://h/Fleet/1"},
                                          {"rel": "last", "href": "http://h/Fleet/1"}]
    json.dumps(second)   # serialisable as it is written


def test_aemp_pages_of_one_hundred(tmp_path):
    from collector.publish.aemp import snapshot
    from collector.query.run import run_sql
    st = Store(tmp_path / "p.duckdb")
    rows = [("c", f"m{i:03d}", wire.CycleSummary(0, "cleaning", 1765000000.0 + i,
                                                 1765000020.0 + i, "fub", None, None, 0.01))
            for i in range(230)]
    st.insert_cycles(rows, 1765000000.0)
    st.close()
    pages = snapshot(lambda q: run_sql(str(tmp_path / "p.duckdb"), q), "http://h")
    assert [len(p["Fleet"]["Equipment"]) for p in pages] == [100, 100, 30]
    assert pages[0]["Fleet"]["Links"][1] == {"rel": "next", "href": "http://h/Fleet/2"}
    assert [x["rel"] for x in pages[2]["Fleet"]["Links"]] == ["self", "prev", "last"]


def test_aemp_snapshot_served_over_http(tmp_path):
    """A real `fleet-collector aemp --serve` process: the pages over HTTP equal the
    snapshot, other paths and methods are refused, a late cycle shows after the refresh,
    a customer sees only its machines, SIGTERM stops it with status 0."""
    import json
    import signal
    import urllib.error
    import urllib.request

    from collector.publish.aemp import snapshot
    from collector.query.run import run_sql
    from tests.fleet import free_port, wait_until
    db = tmp_path / "h.duckdb"
    st = Store(db)
    rows = [(c, f"{c}-m{i:03d}", wire.CycleSummary(0, "short_loading", 1765000000.0 + i,
                                                   1765000030.0 + i, "flbfub", 3.0, 5.0, 0.1))
            for c, n in (("acme", 150), ("rival", 3)) for i in range(n)]
    st.insert_cycles(rows, 1765000000.0)
    st.close()
    port = free_port()

    def serve(*extra):
        return subprocess.Popen([sys.executable, "-m", "collector.cli", "aemp", "--db", str(db),
                                 "--serve", f"127.0.0.1:{port}", "--refresh", "0.5", *extra],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def get(path, method="GET"):
        req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", method=method,
                                     headers={"Accept": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=10) as r:
                return r.status, json.loads(r.read() or b"null")
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"null")

    def up():
        try:
            return get("/Fleet/1")[0] == 200
        except OSError:
            return False

    p = serve()
    try:
        wait_until(lambda: up() or p.poll() is not None, 30, "the AEMP server")
        base = f"http://127.0.0.1:{port}"
        want = snapshot(lambda q: run_sql(str(db), q), base_url=base)
        for k in (1, 2):              # the same but for snapshotTime (when each was taken)
            code, got = get(f"/Fleet/{k}")
            assert code == 200 and got["Fleet"]["snapshotTime"].endswith("Z")
            got["Fleet"]["snapshotTime"] = want[k - 1]["Fleet"]["snapshotTime"]
            assert got == want[k - 1]
        assert get("/Fleet")[1]["Fleet"]["Equipment"] == want[0]["Fleet"]["Equipment"]
        assert want[0]["Fleet"]["Links"][1] == {"rel": "next", "href": f"{base}/Fleet/2"}
        assert get("/Fleet/3")[0] == 404 and get("/machines")[0] == 404
        assert get("/Fleet/1", "POST")[0] == 405 and get("/Fleet/1", "HEAD")[0] == 200
        for method in ("OPTIONS", "TRACE", "PROPFIND", "DELETE", "BREW"):
            assert get("/Fleet/1", method)[0] == 405, method
        st = Store(db)        # a late cycle, while the server runs (it reads read-only)
        st.insert_cycles([("acme", "acme-m000", wire.CycleSummary(
            1, "short_loading", 1765000100.0, 1765000130.0, "flbfub", 3.0, 4.0, 0.1))],
            1765000200.0)
        st.close()
        wait_until(lambda: get("/Fleet/1")[1]["Fleet"]["Equipment"][0]
                   ["CumulativeLoadCount"]["Count"] == 2, 20, "the refreshed snapshot")
        p.send_signal(signal.SIGTERM)
        assert p.wait(30) == 0
        out = p.stdout.read()
        assert "AEMP snapshot served at http://127.0.0.1:" in out and "AEMP server stopped" in out
        p = serve("--customer", "rival")
        wait_until(lambda: up() or p.poll() is not None, 30, "the AEMP server")
        items = get("/Fleet/1")[1]["Fleet"]["Equipment"]
        assert [i["EquipmentHeader"]["EquipmentID"] for i in items] == [
            f"rival-m{i:03d}" for i in range(3)]
    finally:
        if p.poll() is None:
            p.kill()
        p.wait(10)
    bad = subprocess.run([sys.executable, "-m", "collector.cli", "aemp", "--db", str(db),
                          "--serve", "127.0.0.1"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "expected HOST:PORT" in bad.stderr


def test_aemp_http_bounds_slow_and_idle_clients(tmp_path, monkeypatch):
    """Idle connections that never send a request are cut after REQUEST_TIMEOUT, and
    past MAX_CONNECTIONS new ones are closed at once: the server keeps answering."""
    import socket
    import threading
    import urllib.request

    from collector.publish import aemp_http
    from collector.query.run import run_sql
    monkeypatch.setattr(aemp_http, "REQUEST_TIMEOUT", 0.5)
    monkeypatch.setattr(aemp_http._Handler, "timeout", 0.5)
    monkeypatch.setattr(aemp_http, "MAX_CONNECTIONS", 8)
    db = tmp_path / "f.duckdb"
    st = Store(db)
    st.upsert_machine(wire.Hello(1, "c", "m1", "L120", 6.0, "t"), 1.78e9)
    st.close()
    stop, url = threading.Event(), []
    t = threading.Thread(target=aemp_http.serve_snapshot, args=(
        lambda q: run_sql(str(db), q), "127.0.0.1", 0, stop), kwargs={"ready": url.append},
        daemon=True)
    t.start()
    try:
        for _ in range(100):
            if url:
                break
            time.sleep(0.05)
        host, port = url[0].split("/")[2].split(":")
        idle = [socket.create_connection((host, int(port))) for _ in range(20)]
        time.sleep(1.5)                          # the idle ones are cut off
        with urllib.request.urlopen(url[0], timeout=5) as r:
            assert r.status == 200
        for s in idle:
            s.settimeout(2)
            assert s.recv(1) == b""              # closed by the server
            s.close()
    finally:
        stop.set()
        t.join(10)


def test_operator_profile(tmp_path):
    """operator_profile, per customer and operator over every cycle: machines driven,
    loading cycles, tonnes, fuel, cycle hours and the ratios; cycles without an operator
    form their own row (NULL). Hand-built cycles, every figure computed by hand."""
    def c(seq, kind, start, end, load, fuel, op):
        return wire.CycleSummary(seq, kind, T0 + start, T0 + end, "flbfub", 3.0, load, fuel,
                                 operator=op)
    m1 = [c(0, "short_loading", 0, 36, 5.0, 0.2, "ann"),
          c(1, "long_loading", 40, 112, 6.0, 0.4, "ann"),
          c(2, "cleaning", 120, 300, None, 0.3, "ann"),      # no load: counts time and fuel
          c(3, "short_loading", 400, 436, 4.0, 0.1, "bob")]
    m2 = [c(0, "short_loading", 0, 36, 3.0, 0.1, "ann"),
          c(1, "dormant", 40, 400, None, 0.05, None)]
    st = _hand_built(tmp_path, {"m1": m1, "m2": m2})
    try:
        rows = st.con.execute(
            "SELECT operator, machines, loads, tonnes, fuel_l, cycle_h, tonnes_per_cycle_h, "
            "tonnes_per_l, load_mean FROM operator_profile WHERE customer_id = 'c' "
            "ORDER BY operator NULLS LAST").fetchall()
    finally:
        st.close()
    # ann: 36 + 72 + 180 + 36 = 324 s = 0.09 h; 14 t; 1.0 l; loads 5, 6, 3
    # bob: 36 s = 0.01 h; 4 t; 0.1 l
    # no operator: the dormant 360 s = 0.1 h, no tonnes, 0.05 l
    want = [("ann", 2, 3, 14.0, 1.0, 0.09, 14.0 / 0.09, 14.0, 14.0 / 3),
            ("bob", 1, 1, 4.0, 0.1, 0.01, 400.0, 40.0, 4.0),
            (None, 1, 0, 0.0, 0.05, 0.1, 0.0, 0.0, None)]
    assert len(rows) == len(want)
    for got, exp in zip(rows, want, strict=True):
        assert got[:3] == exp[:3]
        assert got[3:8] == pytest.approx(exp[3:8], rel=1e-9)
        assert got[8] == (None if exp[8] is None else pytest.approx(exp[8], rel=1e-9))


def _catalog(tmp_path, weights):
    """A catalog whose every option holds for every machine, weights as given."""
    lines = []
    for i, w in enumerate(weights):
        lines += ["[[option]]", f'id = "opt_{i}"', f'name = "Option {i}"', f"weight = {w}",
                  'why = "pinned"',
                  'conditions = [{ figure = "operating_h", op = ">=", value = 0, '
                  'label = "hours" }]', ""]
    p = tmp_path / "cat.toml"
    p.write_text("\n".join(lines))
    return p


WEIGHTS = [20, 95, 50, 5, 70, 60]


def test_recommendations_rank_by_descending_weight(fleet_db, tmp_path):
    path, _ = fleet_db
    cat = _catalog(tmp_path, WEIGHTS)
    st = Store(path)
    try:
        _, recs = match(st.query, load_catalog(str(cat)))
    finally:
        st.close()
    by: dict[str, list[int]] = {}
    for r in recs:
        by.setdefault(r.machine_id, []).append(r.option.weight)
    assert by and all(w == sorted(WEIGHTS, reverse=True) for w in by.values()), by
    # the CLI: numbered in that order, and its JSON Lines too
    r = subprocess.run([sys.executable, "-m", "collector.cli", "match", "--db", str(path),
                        "--customer", "pit", "--catalog", str(cat)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    shown = [ln.strip() for ln in r.stdout.splitlines() if ln.startswith("  ") and
             ln.strip()[:1].isdigit()]
    order = [WEIGHTS[int(s.split("Option ")[1].split(":")[0].split()[0])] for s in shown]
    n = len(WEIGHTS)
    assert len(order) == 2 * n and order[:n] == sorted(WEIGHTS, reverse=True), shown
    assert [s.split(".")[0] for s in shown[:n]] == [str(i) for i in range(1, n + 1)]
    j = subprocess.run([sys.executable, "-m", "collector.cli", "match", "--db", str(path),
                        "--customer", "pit", "--catalog", str(cat), "--json"],
                       capture_output=True, text=True, timeout=60)
    rows = [json.loads(x) for x in j.stdout.splitlines()]
    first = [x["weight"] for x in rows if x["machine_id"] == rows[0]["machine_id"]]
    assert first == sorted(WEIGHTS, reverse=True)
