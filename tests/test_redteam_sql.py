"""The SQL face is read-only by construction, bounded in time, memory and concurrency
(red-team findings: EXPLAIN ANALYZE DELETE deleted every row through a running
collector, COPY ... TO overwrote its sidecar file, one long query held every other, a
tenant query grew the collector by 6 GB)."""

from __future__ import annotations

import os
import time

import pytest

from collector.access.tenant import tenant_query
from collector.publish.export import export_parquet
from collector.query import guard
from collector.query import rows as rows_mod
from collector.query.guard import check_read_only
from tests.test_rules import cycle

REFUSED = [
    "EXPLAIN ANALYZE SELECT count(*) FROM cycles",     # it runs what it explains
    "EXPLAIN ANALYZE DELETE FROM cycles",
    "SELECT 1; SELECT 2",                              # one statement at a time
    "SELECT 1; DELETE FROM cycles",
    "DELETE FROM cycles",
    "UPDATE cycles SET seq = seq + 1",
    "INSERT INTO machines (machine_id) VALUES ('x')",
    "CREATE TABLE x AS SELECT 1",
    "DROP TABLE cycles",
    "COPY cycles TO 'leak.csv'",
    "COPY (SELECT 1) TO 't.duckdb.collector.json' (FORMAT json)",
    "EXPORT DATABASE 'dump'",
    "ATTACH 'other.duckdb' AS o",
    "DETACH o",
    "PRAGMA database_list",
    "SET threads = 1",
    "RESET threads",
    "CALL pragma_version()",
    "INSTALL httpfs",
    "LOAD httpfs",
    "CHECKPOINT",
    "VACUUM",
    "BEGIN TRANSACTION",
]
ALLOWED = [
    "SELECT count(*) FROM cycles",
    "WITH a AS (SELECT seq FROM cycles) SELECT max(seq) FROM a",
    "FROM cycles SELECT count(*)",
    "VALUES (1), (2)",
    "EXPLAIN SELECT count(*) FROM cycles",
    "/* a comment */ SELECT 1",
]


@pytest.fixture
def db(tenant_db):
    """A fleet file with one machine and three cycles (conftest's tenant_db)."""
    return tenant_db


@pytest.mark.parametrize("sql", REFUSED)
def test_only_one_plain_query_passes_the_check(db, sql, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(guard.ReadOnlyError):
        check_read_only(db.reader, sql)
    r = db.query(sql)
    assert r.error is not None, sql
    assert db.query("SELECT count(*) FROM cycles").rows == [[3]]
    assert not {"leak.csv", "dump", "other.duckdb", "t.duckdb.collector.json"} & \
        set(os.listdir(tmp_path))


@pytest.mark.parametrize("sql", ALLOWED)
def test_queries_pass(db, sql):
    r = db.query(sql)
    assert r.error is None and r.rows, (sql, r)


def test_the_read_only_transaction_holds_without_the_check(db, monkeypatch):
    """Second wall: with the statement check switched off, the query's transaction still
    cannot write."""
    monkeypatch.setattr(rows_mod, "check_read_only", lambda con, sql: None)
    for q in ("DELETE FROM cycles", "UPDATE cycles SET seq = seq + 100",
              "CREATE TABLE x AS SELECT 1", "INSERT INTO machines (machine_id) VALUES ('y')",
              "EXPLAIN ANALYZE DELETE FROM cycles"):
        r = db.query(q)
        assert r.error is not None and "read-only" in r.error, (q, r)
    assert db.query("SELECT count(*) FROM cycles").rows == [[3]]
    assert db.query("SELECT count(*) FROM machines").rows == [[1]]
    # the reader goes on after a refused write (its transaction was rolled back)
    assert db.query("SELECT max(seq) FROM cycles").rows == [[2]]
    # and the ingest connection is not caught in a read-only transaction
    db.insert_cycles([("acme", "m1", cycle(3))], time.time())
    assert db.query("SELECT count(*) FROM cycles").rows == [[4]]


def test_a_confined_store_touches_no_file_but_its_own_and_the_export(db, tmp_path,
                                                                      monkeypatch):
    """Third wall, the one that holds for SELECT itself (read_text is a query): a serving
    collector's database reads and writes no file but its own and the export's."""
    secret = tmp_path / "secret.key"
    secret.write_text("PRIVATE")
    exp = tmp_path / "lake"
    db.confine([exp])
    r = db.query(f"SELECT content FROM read_text('{secret}')")
    assert r.error is not None and "disabled by configuration" in r.error, r
    r = db.query(f"SELECT * FROM read_csv('{tmp_path / 't.duckdb.commits'}')")
    assert r.error is not None and "disabled by configuration" in r.error, r
    monkeypatch.setattr(rows_mod, "check_read_only", lambda con, sql: None)
    for q in (f"COPY cycles TO '{tmp_path / 'leak.csv'}'",
              "SET enable_external_access = true", "SET allowed_directories = ['/']",
              "SET lock_configuration = false"):
        assert db.query(q).error is not None, q
    assert not (tmp_path / "leak.csv").exists()
    assert export_parquet(db.reader, exp) == 3               # the export still works
    assert len(list((exp / "cycles").rglob("*.parquet"))) == 1      # and the registry's
    assert len(list((exp / "machines").rglob("*.parquet"))) == 1
    db.insert_cycles([("acme", "m1", cycle(3))], time.time())   # so does the ingest
    db.checkpoint()
    assert db.query("SELECT count(*) FROM cycles").rows == [[4]]


def test_a_memory_limit_that_duckdb_refuses_is_a_clear_error(db):
    with pytest.raises(ValueError, match="memory limit 'lots'"):
        db.confine([], "lots")


def test_a_tenant_query_is_capped_at_its_memory(db):
    """The red team's query took the collector from 206 MB to 6.6 GB."""
    hog = "SELECT len(list(i)) FROM range(40000000) t(i)"       # 320 MB of list
    r = tenant_query(db.reader, "acme", hog, memory=64 << 20)
    assert r.error is not None and "Out of Memory" in r.error, r
    # the cap is the copy of the rows plus the allowance, not less: a query within it runs
    r = tenant_query(db.reader, "acme", "SELECT len(list(i)) FROM range(1000000) t(i)",
                     memory=64 << 20)
    assert r.error is None and r.rows == [[1000000]], r
    r = tenant_query(db.reader, "acme", "SELECT count(*) FROM cycles", memory=64 << 20)
    assert r.rows == [[3]]
