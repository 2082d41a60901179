"""`fleet-collector sql` never loses rows silently: all rows for --csv/--json, streamed
(directly and through a running collector); --max-rows and the table's cap say on stderr
how many rows were left out."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from collector.store.db import Store
from shared import wire
from tests.fleet import Procs, free_port, wait_until

N = 12345          # more than the 10000 rows the table (and the old default) shows


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    path = tmp_path_factory.mktemp("sql") / "fleet.duckdb"
    st = Store(path)
    t0 = 1765000000.0
    st.upsert_machine(wire.Hello(1, "acme", "m1", "L120", 6.0, "t"), t0)
    st.insert_cycles([("acme", "m1", wire.CycleSummary(i, "short_loading", t0 + 40 * i,
                                                       t0 + 40 * i + 30, "flbfub", 2.0, 5.0,
                                                       0.1)) for i in range(N)], t0)
    st.close()
    return path


def sql(db, *args):
    return subprocess.run([sys.executable, "-m", "collector.cli", "sql", "--db", str(db),
                           *args], capture_output=True, text=True, timeout=120)


Q = "SELECT seq, kind FROM cycles ORDER BY seq"


def check_all_rows(db, customer=()):
    r = sql(db, "--csv", *customer, Q)
    lines = r.stdout.splitlines()
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert lines[0] == "seq,kind" and len(lines) == N + 1
    assert [int(x.split(",")[0]) for x in lines[1:]] == list(range(N))
    r = sql(db, "--json", *customer, Q)
    rows = [json.loads(x) for x in r.stdout.splitlines()]
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert [x["seq"] for x in rows] == list(range(N))

    r = sql(db, "--csv", "--max-rows", "100", *customer, Q)
    assert r.returncode == 0 and len(r.stdout.splitlines()) == 101
    assert f"100 rows shown, {N - 100} more rows left out (--max-rows 100)" in r.stderr
    r = sql(db, *customer, Q)                                   # the table: capped, said
    out = r.stdout.splitlines()
    assert r.returncode == 0 and len(out) == 2 + 10000 + 1
    assert out[-1] == f"(10000 rows; {N - 10000} more rows left out)"
    assert f"{N - 10000} more rows left out" in r.stderr and "--max-rows" in r.stderr
    r = sql(db, "--max-rows", str(N), *customer, Q)             # all of them: no note
    assert r.returncode == 0 and r.stdout.splitlines()[-1] == f"({N} rows)"
    assert r.stderr == ""


def test_all_rows_directly(db):
    check_all_rows(db)
    check_all_rows(db, ("--customer", "acme"))
    r = sql(db, "--max-rows", "0", Q)
    assert r.returncode == 2 and "--max-rows 0" in r.stderr


def test_all_rows_through_a_running_collector(db, tmp_path):
    procs = Procs(tmp_path)
    try:
        col = procs.collector(db, free_port())
        check_all_rows(db)
        check_all_rows(db, ("--customer", "acme"))
        big = 300_000                       # 60 parts of 5000 rows
        r = sql(db, "--csv", f"SELECT range AS i FROM range({big})")
        assert r.returncode == 0 and r.stdout.splitlines()[1:] == [str(i) for i in range(big)]
        # a reader that stops (| head) frees the collector: the next query is answered
        p = subprocess.Popen([sys.executable, "-m", "collector.cli", "sql", "--db", str(db),
                              "--csv", "--timeout", "120",
                              "SELECT range, repeat('x', 50) FROM range(50000000)"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        assert p.stdout.readline().startswith(b"range,")
        p.stdout.close()
        assert p.wait(30) == 0
        t0 = time.monotonic()
        assert sql(db, "--csv", "SELECT 42 AS x").stdout.split() == ["x", "42"]
        assert time.monotonic() - t0 < 15
        wait_until(lambda: "the requester left after" in col.log_path.read_text(), 10,
                   "the collector to notice")
        r = sql(db, "EXPLAIN ANALYZE DELETE FROM cycles")    # it would run the DELETE
        assert r.returncode == 2 and "only queries are allowed" in r.stderr, r.stderr
        assert sql(db, "--csv", "SELECT count(*) AS n FROM cycles").stdout.split() == [
            "n", str(N)]
        r = sql(db, "--csv", "SELECT * FROM nope")
        assert r.returncode == 2 and "nope does not exist" in r.stderr
        # an answer that cannot complete in --timeout is an error, never a shorter output
        r = sql(db, "--csv", "--timeout", "1",
                "SELECT range, repeat('x', 100) FROM range(50000000)")
        assert r.returncode == 2 and "1 s limit" in r.stderr, r.stderr[-300:]
    finally:
        procs.cleanup()


class _Bytes:
    def __init__(self, b: bytes) -> None:
        self.b = b

    def to_bytes(self) -> bytes:
        return self.b


class _Reply:
    def __init__(self, res: wire.SqlResult, meta: dict | None) -> None:
        class Ok:
            payload = _Bytes(wire.encode(res))
            attachment = None if meta is None else _Bytes(json.dumps(meta).encode())
        self.ok = Ok


class _Session:
    def __init__(self, replies) -> None:
        self.replies = replies

    def get(self, *a, **kw):
        return iter(self.replies)

    def liveliness(self):
        return self

    def declare_token(self, key):
        return key

    def close(self) -> None:
        pass


def _part(i, rows, sent, last=False, left_out=0, exact=True, error=None):
    res = wire.SqlResult(wire.SCHEMA_VERSION, ["i"], ["BIGINT"], [[r] for r in rows],
                         error=error)
    return _Reply(res, {"part": i, "last": last, "rows": sent, "left_out": left_out,
                        "exact": exact})


def _fetch(monkeypatch, replies):
    from collector.query import remote
    monkeypatch.setattr(remote, "collector_info", lambda db: {
        "listen": ["tcp/127.0.0.1:1"], "sql_key": "fleet/collector/x/sql"})
    monkeypatch.setattr(remote, "open_session", lambda conf, what: _Session(replies))
    with remote.CollectorRows("x.duckdb", "SELECT 1", None, 5.0) as rows:
        out = [r[0] for part in rows.chunks() for r in part]
        return out, rows.left_out, rows.exact


def test_the_collector_stream_is_checked(monkeypatch):
    """Parts in order ending with the end marker give the rows; a part missing, an end
    marker missing or a row count that does not add up is an error, never fewer rows."""
    from collector.query.guard import QueryError
    from shared.errors import UsageError
    good = [_part(0, [0, 1], 2), _part(1, [2], 3), _part(2, [], 3, True, 7, False)]
    assert _fetch(monkeypatch, good) == ([0, 1, 2], 7, False)
    with pytest.raises(UsageError, match="part 2 of the result where part 1 was due"):
        _fetch(monkeypatch, [good[0], good[2]])
    with pytest.raises(UsageError, match="broke off after 3 rows"):
        _fetch(monkeypatch, good[:2])
    with pytest.raises(UsageError, match="the collector sent 4 rows, 3 arrived"):
        _fetch(monkeypatch, [good[0], good[1], _part(2, [], 4, True)])
    with pytest.raises(QueryError, match="boom"):
        _fetch(monkeypatch, [good[0], _part(1, [], 2, True, error="boom")])
    with pytest.raises(UsageError, match="did not answer"):
        _fetch(monkeypatch, [])
    # a collector of an earlier release: one reply, its truncated flag says "more"
    old = wire.SqlResult(wire.SCHEMA_VERSION, ["i"], ["BIGINT"], [[5]], truncated=True)
    assert _fetch(monkeypatch, [_Reply(old, None)]) == ([5], 1, False)


def test_office_commands_refuse_a_partial_result(db):
    """match, report, aemp and representative work on every row of their queries: more
    rows than their cap is an error, not a report on part of the data."""
    from collector.query.run import complete
    from shared.errors import UsageError
    assert len(complete(str(db), N, 30.0)("SELECT * FROM cycles").rows) == N
    with pytest.raises(UsageError, match=f"more than {N - 1} rows"):
        complete(str(db), N - 1, 30.0)("SELECT * FROM cycles")


def test_query_errors_are_one_line_with_their_place(db, tmp_path):
    """DuckDB's multi-line messages (a LINE and a caret under it) come as one line that
    says where: line and column."""
    for query, head, where in [
            ("SELECT nonsense FROM cycles", 'Referenced column "nonsense" not found',
             "(line 1, column 8: SELECT nonsense FROM cycles)"),
            ("SELEC 1", 'syntax error at or near "SELEC"', "(line 1, column 1: SELEC 1)"),
            ("SELECT 1\nFROM nothere", "Table with name nothere does not exist",
             "(line 2, column 6: FROM nothere)"),
            ("SELECT " + "seq, " * 30 + "nonsense FROM cycles", '"nonsense" not found',
             "seq, seq, nonsense FROM cycles)")]:
        r = sql(db, query)
        assert r.returncode == 2 and r.stdout == ""
        assert len(r.stderr.splitlines()) == 1 and r.stderr.startswith("error: "), r.stderr
        assert head in r.stderr and r.stderr.rstrip().endswith(where), r.stderr
        assert "column" not in r.stderr.split("(line")[-1] or "..." not in r.stderr


def test_a_file_that_is_no_database_is_named_as_such(tmp_path):
    """Not 'in use by another process': what it is, in one line, exit 2."""
    bad = tmp_path / "blocks" / "notes.duckdb"                # "lock" in its path
    bad.parent.mkdir()
    bad.write_text("t,shaft_speed\n0,1\n")
    for args in (["sql", "--db", str(bad), "SELECT 1"], ["machines", "--db", str(bad)]):
        r = subprocess.run([sys.executable, "-m", "collector.cli", *args],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
        assert "cannot be opened" in r.stderr and "not a valid DuckDB database file" in \
            r.stderr and "in use" not in r.stderr
