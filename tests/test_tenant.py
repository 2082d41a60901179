"""Tenant SQL: a customer's analyst sees only its rows and cannot reach anything else."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from collector.store.db import Store
from shared import wire
from tests.fleet import Procs, free_port


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    path = tmp_path_factory.mktemp("tenant") / "fleet.duckdb"
    st = Store(path)
    t0 = 1765000000.0
    rows = []
    for cust, n in (("acme", 7), ("rival", 5)):
        st.upsert_machine(wire.Hello(1, cust, f"{cust}-m", "L120", 6.0, "t"), t0)
        rows += [(cust, f"{cust}-m", wire.CycleSummary(i, "short_loading", t0 + 40 * i,
                                                       t0 + 40 * i + 30, "flbfub", 2.0, 5.0,
                                                       0.1)) for i in range(n)]
    st.insert_cycles(rows, t0)
    # measured operating time: half an hour of acme's, a whole hour of rival's
    hour = int(t0 // 3600 * 3600)
    st.upsert_operating([("acme", "acme-m", wire.OperatingHour("s", hour, 1800.0, 1700.0, 9.0)),
                         ("rival", "rival-m", wire.OperatingHour("s", hour, 3600.0, 3500.0,
                                                                 20.0))], t0)
    st.close()
    return path


def sql(db, query, customer="acme", extra=()):
    return subprocess.run([sys.executable, "-m", "collector.cli", "sql", "--db", str(db),
                           "--customer", customer, "--csv", *extra, query],
                          capture_output=True, text=True, timeout=60)


HOSTILE = [
    ("SELECT count(*) FROM fleet.cycles", "does not exist"),
    ("SELECT * FROM read_csv('/etc/passwd')", "Permission Error"),
    ("SELECT * FROM read_parquet('/tmp/*.parquet')", "Permission Error"),
    ("COPY cycles TO '/tmp/leak.csv'", "only queries are allowed"),
    ("ATTACH '/tmp/x.duckdb' AS x", "only queries are allowed"),
    ("INSTALL httpfs", "only queries are allowed"),
    ("SET enable_external_access = true", "only queries are allowed"),
    ("DELETE FROM cycles", "only queries are allowed"),
    ("SELECT 1; DROP TABLE cycles", "only queries are allowed"),   # statement by statement
    ("CREATE TABLE x AS SELECT 1", "only queries are allowed"),
]


def test_sees_only_its_rows_offline(db):
    r = sql(db, "SELECT customer_id, count(*) AS n FROM cycles GROUP BY 1")
    assert r.returncode == 0 and r.stdout.splitlines() == ["customer_id,n", "acme,7"]
    r = sql(db, "SELECT count(*) AS n FROM machine_profile")
    assert r.stdout.splitlines() == ["n", "1"]
    assert sql(db, "SELECT count(*) AS n FROM machines").stdout.splitlines() == ["n", "1"]


def test_the_tenant_copy_holds_its_operating_hours_and_views_over_them(db):
    """The copy holds the customer's own operating hours (not the other's), and the views
    read them: acme's 7 cycles of 30 s with 5 t each, over its measured half hour."""
    r = sql(db, "SELECT count(*) AS n, sum(logged_s) AS s, sum(fuel_l) AS l FROM operating")
    assert r.returncode == 0 and r.stdout.splitlines() == ["n,s,l", "1,1800.0,9.0"], r.stderr
    r = sql(db, "SELECT machine_id, operating_h, round(short_loading_h, 4) AS short_h, "
                "loads, tonnes, tonnes_per_h, engine_h, fuel_total_l FROM machine_profile")
    assert r.stdout.splitlines() == [
        "machine_id,operating_h,short_h,loads,tonnes,tonnes_per_h,engine_h,fuel_total_l",
        "acme-m,0.5,0.0583,7,35.0,70.0,0.4722222222222222,9.0"], r.stdout


@pytest.mark.parametrize("query,needle", HOSTILE)
def test_hostile_queries_are_refused(db, query, needle):
    r = sql(db, query)
    assert r.returncode == 2 and needle in r.stderr, r.stderr


def test_row_and_time_limits(db):
    r = sql(db, "SELECT * FROM range(100000)", extra=("--max-rows", "10"))
    assert r.returncode == 0 and len(r.stdout.splitlines()) == 11
    t0 = time.monotonic()
    r = sql(db, "SELECT sum(a.range * b.range) FROM range(300000) a, range(300000) b",
            extra=("--timeout", "1"))
    assert r.returncode == 2 and "limit" in r.stderr
    assert time.monotonic() - t0 < 30


def test_through_a_running_collector(db, tmp_path):
    procs = Procs(tmp_path)
    try:
        port = free_port()
        procs.collector(db, port)
        r = sql(db, "SELECT customer_id, count(*) AS n FROM cycles GROUP BY 1", "rival")
        assert r.returncode == 0 and r.stdout.splitlines() == ["customer_id,n", "rival,5"]
        r = sql(db, "SELECT * FROM read_csv('/etc/passwd')", "rival")
        assert r.returncode == 2 and "Permission Error" in r.stderr
        r = sql(db, "SELECT 1", "bad/customer")
        assert r.returncode == 2 and "is not an id" in r.stderr
    finally:
        procs.cleanup()
