"""Red team (third round): a customer's query is bounded in temporary disk as in memory
and time, and queries whose requesters gave up do not hold the SQL face."""

from __future__ import annotations

import json
import os
import time
import uuid
from pathlib import Path

import pytest
import zenoh

from collector.access.tenant import tenant_query
from shared import wire
from shared.zconfig import client_config
from tests.fleet import free_port

#: sorts more than the memory cap: must spill (or fail) to finish
BIG_SORT = "SELECT max(x) FROM (SELECT row_number() OVER (ORDER BY h) x FROM " \
           "(SELECT md5(i::VARCHAR) h FROM range(3000000) t(i)))"
#: a query that runs for hours (a sum over 10^13 rows)
ENDLESS = "SELECT sum(i % 7) FROM range(10000000000000) t(i)"


def test_a_tenant_spills_beside_the_database_within_its_cap(tenant_db, tmp_path,
                                                           monkeypatch):
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)             # DuckDB's default spill: ./.tmp of an in-memory db
    (work / ".tmp").write_text("")       # ... which cannot be made here: a spill there fails
    con = tenant_db.reader_cursor()
    spill = Path(str(tenant_db.path) + ".tenant-tmp")
    # past its memory, within its disk: it spills beside the database, then cleans up
    res = tenant_query(con, "acme", BIG_SORT, memory=48 << 20, temp=1 << 30, timeout=120)
    assert res.error is None and res.rows == [[3000000]], res.error
    assert spill.is_dir() and list(spill.iterdir()) == []
    # past both: DuckDB's out-of-memory error, naming the disk cap
    res = tenant_query(con, "acme", BIG_SORT, memory=48 << 20, temp=16 << 20, timeout=120)
    assert res.error is not None and "max_temp_directory_size" in res.error, res.error
    assert list(spill.iterdir()) == []
    assert [p.name for p in work.iterdir()] == [".tmp"]    # never the working directory
    # the cap cannot be lifted from inside
    res = tenant_query(con, "acme", "SELECT 1 FROM (SELECT set_config('temp_directory', "
                       "'/tmp/x')) t", memory=48 << 20)
    assert res.error is not None
    con.close()


def _sql_key(db: Path) -> str:
    return json.loads(Path(str(db) + ".collector.json").read_text())["sql_key"]


def _stream(session, key: str, sql: str, timeout: float):
    """A streamed query as `fleet-collector sql` sends it: a reader token, then the query;
    the replies' channel."""
    reader = uuid.uuid4().hex
    token = session.liveliness().declare_token(f"{key}/reader/{reader}")
    replies = session.get(f"{key}?stream=100;reader={reader}",
                          payload=wire.encode(wire.SqlQuery(wire.SCHEMA_VERSION, sql,
                                                            10, None, timeout)),
                          timeout=timeout + 5, consolidation=zenoh.ConsolidationMode.NONE,
                          handler=zenoh.handlers.FifoChannel(8))
    return token, replies


def test_abandoned_queries_leave_the_face_answering(procs, tmp_path):
    """30 endless queries whose requesters then leave (the 2 workers busy, the queue
    full): within a second or two the face answers again, long before any query's
    timeout; and a query waiting past its own timeout is not run at all."""
    db = tmp_path / "fleet.duckdb"
    port = free_port()
    col = procs.collector(db, port, "--sql-workers", "2")
    key = _sql_key(db)
    conf = client_config([f"tcp/127.0.0.1:{port}"])
    sessions = []
    try:
        for _ in range(30):
            s = zenoh.open(conf)
            sessions.append(s)
            _stream(s, key, ENDLESS, 120)
        time.sleep(1.5)                        # the workers are in the endless queries
    finally:
        for s in sessions:
            s.close()                          # the requesters leave (their tokens go)
    left = time.monotonic()
    with zenoh.open(conf) as s:
        answer = None
        while answer is None and time.monotonic() - left < 20:
            token, replies = _stream(s, key, "SELECT 42 AS x", 10)
            for r in replies:
                if r.ok is not None:
                    msg = wire.decode(r.ok.payload.to_bytes())
                    if msg.error is None and msg.rows:
                        answer = msg.rows
                    elif msg.error is not None and not msg.error.startswith("busy"):
                        pytest.fail(msg.error)
            token.undeclare()
            if answer is None:
                time.sleep(0.2)
        took = time.monotonic() - left
    assert answer == [[42]], "no answer in 20 s"
    assert took < 5.0, f"answered {took:.1f} s after the requesters left"
    assert "the requester left" in col.log_path.read_text()
    assert procs.term(col) == 0


def test_a_query_that_waited_past_its_timeout_is_not_run(tmp_path):
    from collector.ingest.sqlface import SqlFace
    from collector.store.db import Store
    from tests.test_redteam_keys import FakeQuery
    store = Store(str(tmp_path / "f.duckdb"))
    try:
        face = SqlFace(store, "fleet/collector/f-1/sql")
        q = FakeQuery("fleet/collector/f-1/sql", wire.encode(
            wire.SqlQuery(wire.SCHEMA_VERSION, ENDLESS, 10, None, 2.0)))
        t0 = time.monotonic()
        face._answer(store.reader_cursor(), q, None, arrived=time.monotonic() - 3.0)
        assert time.monotonic() - t0 < 1.0
        err = wire.decode(q.replies[0][1]).error
        assert err.startswith("busy:") and "past its timeout" in err, err
    finally:
        store.close()


def test_no_spill_for_an_in_memory_source():
    import duckdb
    con = duckdb.connect()
    from collector.store.schema import table_ddl
    for ddl in table_ddl().values():
        con.execute(ddl)
    before = set(os.listdir("."))
    res = tenant_query(con, "acme", BIG_SORT, memory=32 << 20, timeout=60)
    assert res.error is not None and "Out of Memory" in res.error, res.error
    assert set(os.listdir(".")) == before


SIDE_EFFECT_QUERIES = [
    "SELECT * FROM checkpoint()", "SELECT * FROM force_checkpoint()",
    "FROM CheckPoint()", "SELECT (SELECT count(*) FROM checkpoint()) AS n",
    "WITH x AS (SELECT * FROM query('SELECT 1')) SELECT * FROM x",
    "SELECT * FROM range(2) WHERE 1 IN (SELECT 1 FROM system.main.checkpoint())",
    "EXPLAIN SELECT * FROM checkpoint()", "SELECT * FROM enable_logging()",
    "SELECT * FROM truncate_duckdb_logs()", "SELECT * FROM query_table('cycles')"]


@pytest.mark.parametrize("sql", SIDE_EFFECT_QUERIES)
def test_functions_that_act_are_refused(sql):
    import duckdb

    from collector.query.guard import ReadOnlyError, check_read_only
    with pytest.raises(ReadOnlyError, match="acts"):
        check_read_only(duckdb.connect(), sql)


@pytest.mark.parametrize("sql", ["SELECT 'checkpoint()' AS s", "FROM range(3)",
                                 "SELECT count(*) AS checkpoint FROM range(2)",
                                 "SELECT * FROM duckdb_settings() LIMIT 1"])
def test_reading_queries_pass(sql):
    import duckdb

    from collector.query.guard import check_read_only
    check_read_only(duckdb.connect(), sql)


def test_checkpoint_does_not_reach_the_file(tenant_db):
    """Through the store's read-only face and a tenant's: refused, the WAL untouched."""
    wal = Path(str(tenant_db.path) + ".wal")
    before = wal.stat().st_size if wal.exists() else 0
    res = tenant_db.query("SELECT * FROM checkpoint()")
    assert res.error is not None and "checkpoint() acts" in res.error
    res = tenant_query(tenant_db.reader_cursor(), "acme", "SELECT * FROM checkpoint()")
    assert res.error is not None and "checkpoint() acts" in res.error
    assert (wal.stat().st_size if wal.exists() else 0) == before
