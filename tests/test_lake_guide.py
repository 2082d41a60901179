"""A lake that describes itself (collector/publish/lake_views.py, lake_readme.py): its
views.sql creates every view in plain DuckDB, equal to `sql --lake` and to the database;
every table has a file even when empty; the internal tables sit under _internal/ (a lake
of the layout before is read and moved by the next export); the README describes every
column without the project."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import duckdb
import pytest

from collector.publish import lake_files
from collector.publish.lake import LAKE_TABLES, export_lake, shard_of
from collector.publish.lake_read import open_lake
from collector.publish.lake_readme import COLUMNS, TABLE_ROWS, VIEW_ROWS, readme
from collector.publish.lake_views import table_columns, views_sql
from collector.store.db import Store
from collector.usage.views import VIEWS
from tests.test_lake import (
    SHARD_A,
    _norm,
    assert_files_as_listed,
    assert_lake_same,
    assert_same,
    build,
    cli,
    files,
    snapshot,
)

#: plain DuckDB in a fresh interpreter, none of the project's code importable (-I: no
#: cwd or PYTHONPATH on sys.path): the views from views.sql, machine_profile as JSON
PLAIN = """
import json, sys, duckdb
con = duckdb.connect()
if len(sys.argv) > 1:
    con.execute("SET file_search_path = '" + sys.argv[1] + "'")
con.execute(open(sys.argv[2] if len(sys.argv) > 2 else "views.sql").read())
cur = con.execute("SELECT * FROM machine_profile ORDER BY machine_id")
cols = [d[0] for d in cur.description]
for r in cur.fetchall():
    print(json.dumps(dict(zip(cols, r)), default=str))
assert not any(m.split(".")[0] in ("collector", "shared", "agent") for m in sys.modules)
"""


def plain(cwd: Path, *args: str) -> list[dict]:
    r = subprocess.run([sys.executable, "-I", "-c", PLAIN, *args], cwd=cwd,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return [{k: _norm(v) for k, v in json.loads(x).items()} for x in r.stdout.splitlines()]


def test_plain_duckdb_creates_every_view_from_views_sql(tmp_path):
    db = tmp_path / "a.duckdb"
    st = Store(db)
    try:
        build(st, SHARD_A, 1)
    finally:
        st.close()
    out = tmp_path / "lake"
    assert cli("export", "--db", str(db), "--out", str(out)).returncode == 0
    assert (out / "views.sql").read_text() == views_sql()
    # from the lake's folder, and from elsewhere with the lake as the search path
    here = plain(out)
    there = plain(tmp_path, str(out), str(out / "views.sql"))
    r = cli("sql", "--lake", str(out), "--json",
            "SELECT * FROM machine_profile ORDER BY machine_id")
    assert r.returncode == 0, r.stderr
    on_lake = [{k: _norm(v) for k, v in json.loads(x).items()} for x in r.stdout.splitlines()]
    r = cli("sql", "--db", str(db), "--json",
            "SELECT * FROM machine_profile ORDER BY machine_id")
    on_db = [{k: _norm(v) for k, v in json.loads(x).items()} for x in r.stdout.splitlines()]
    assert len(on_db) == 5 and here == there == on_lake == on_db
    # every view and table, row for row, against the database
    con = duckdb.connect()
    st = duckdb.connect(str(db), read_only=True)
    try:
        con.execute(f"SET file_search_path = '{out}'")
        con.execute((out / "views.sql").read_text())
        assert_same(st, con)
        # the views follow the search path: the lake moved, a database that kept them
        moved = tmp_path / "moved"
        shutil.move(out, moved)
        con.execute(f"SET file_search_path = '{moved}'")
        assert snapshot(con, "machine_profile") == snapshot(st, "machine_profile")
    finally:
        con.close()
        st.close()


def same_as_lake(db: duckdb.DuckDBPyConnection, out: Path) -> None:
    """Every view over the lake equals the database's (some without rows)."""
    con = open_lake(out)
    try:
        assert_same(db, con, min_rows=0)
    finally:
        con.close()


def test_every_table_has_a_file_even_when_empty(tmp_path):
    """A collector without tickets (or any table's rows) writes the table's empty file,
    with the columns of a file with rows: the documented glob finds it, reads no row; the
    views over it work; rows added replace it, rows gone bring it back."""
    st = Store(tmp_path / "a.duckdb")
    try:
        build(st, SHARD_A, 1)
        full = tmp_path / "full"
        export_lake(st.con, full)
        st.con.execute("CREATE TABLE kept AS SELECT * FROM tickets").fetchall()
        st.con.execute("DELETE FROM tickets").fetchall()
        st.con.execute("DELETE FROM operating").fetchall()
        out = tmp_path / "lake"
        export_lake(st.con, out)
        key = lake_files.empty_key("tickets")
        assert key == "customer_id=__HIVE_DEFAULT_PARTITION__/day=__HIVE_DEFAULT_PARTITION__"
        for table in ("tickets", "operating"):
            glob = lake_files.pattern(table)
            assert sorted(str(p.relative_to(out / table)) for p in (out / table).glob(glob)
                          ) == [f"{key}/{shard_of(st.con)}.parquet"]
            def scan(lake: Path, table: str = table, glob: str = glob) -> str:
                return (f"read_parquet('{lake}/{table}/{glob}', hive_partitioning = true, "
                        "hive_types = {'customer_id': VARCHAR, 'day': DATE})")
            assert duckdb.sql(f"SELECT count(*) FROM {scan(out)}").fetchall() == [(0,)]
            assert duckdb.sql(f"DESCRIBE SELECT * FROM {scan(out)}").fetchall() == \
                duckdb.sql(f"DESCRIBE SELECT * FROM {scan(full)}").fetchall()
        same_as_lake(st.con, out)
        con = duckdb.connect()
        try:
            con.execute(f"SET file_search_path = '{out}'")
            con.execute((out / "views.sql").read_text())
            assert con.execute("SELECT count(*) FROM ticket_matches").fetchall() == [(0,)]
            assert snapshot(con, "machine_profile") == snapshot(st.con, "machine_profile")
        finally:
            con.close()
        assert_files_as_listed(st.con, out)
        before = files(out)
        guide = {n: (out / n).stat().st_mtime_ns for n in ("views.sql", "README.md")}
        assert export_lake(st.con, out).written() == 0 and files(out) == before
        assert guide == {n: (out / n).stat().st_mtime_ns for n in guide}
        # the rows back: the empty file goes; gone again: it is back
        st.con.execute("INSERT INTO tickets SELECT * FROM kept").fetchall()
        s = export_lake(st.con, out)
        assert s.tables["tickets"]["written"] == s.tables["tickets"]["partitions"] > 5
        assert not (out / "tickets" / key.split("/")[0]).exists()
        same_as_lake(st.con, out)
        st.con.execute("DELETE FROM tickets").fetchall()
        s = export_lake(st.con, out)
        assert s.tables["tickets"]["removed"] > 5
        assert [p.relative_to(out / "tickets") for p in (out / "tickets").glob("*/*/*")] == \
            [Path(key) / f"{shard_of(st.con)}.parquet"]
        same_as_lake(st.con, out)
    finally:
        st.close()


def test_internal_tables_under_internal_and_a_glob_per_table(tmp_path):
    """The day summaries and counts are under _internal/; each table reads whole with
    its own recursive glob."""
    st = Store(tmp_path / "a.duckdb")
    try:
        build(st, SHARD_A, 1)
        out = tmp_path / "lake"
        export_lake(st.con, out)
        assert sorted(p.name for p in out.iterdir()) == sorted(
            [*LAKE_TABLES, "_internal", "_manifests", "views.sql", "README.md"])
        assert sorted(p.name for p in (out / "_internal").iterdir()) == \
            ["cycle_days", "cycle_dists"]
        for table in LAKE_TABLES:
            got = duckdb.sql(f"SELECT count(*) FROM read_parquet('{out}/{table}/**/*.parquet',"
                             " hive_partitioning = true, hive_types = {'customer_id': "
                             "VARCHAR})").fetchall()
            assert got == st.con.execute(f"SELECT count(*) FROM {table}").fetchall(), table
    finally:
        st.close()


@pytest.mark.parametrize("old", ["moved", "two releases"])
def test_a_lake_of_the_layout_before(tmp_path, old):
    """The release before kept cycle_days/ and cycle_dists/ at the lake's root: this
    release reads such a lake (the views from the cycles), and its next export writes
    them under _internal/ and removes the old ones, the cycles untouched; with another
    collector's files left there (an older release's), those stay."""
    st = Store(tmp_path / "a.duckdb")
    try:
        build(st, SHARD_A, 1)
        out = tmp_path / "lake"
        export_lake(st.con, out)
        for t in ("cycle_days", "cycle_dists"):
            os.rename(out / "_internal" / t, out / t)
        (out / "_internal").rmdir()
        (out / "views.sql").unlink()
        (out / "README.md").unlink()
        other = out / "cycle_dists" / "customer_id=acme" / "0123456789ab.parquet"
        if old == "two releases":
            shutil.copy(next((out / "cycle_dists" / "customer_id=acme").glob("*.parquet")),
                        other)
        assert_lake_same(st.con, out, summaries=False, counts=False)
        cycles = {k: v for k, v in files(out).items() if k.startswith("cycles/")}
        s = export_lake(st.con, out)
        assert s.tables["cycle_days"]["written"] == s.tables["cycle_days"]["partitions"] == 2
        assert s.tables["cycle_dists"]["written"] == 2 and s.tables["cycles"]["written"] == 0
        assert {k: v for k, v in files(out).items() if k.startswith("cycles/")} == cycles
        left = sorted(str(p.relative_to(out)) for t in ("cycle_days", "cycle_dists")
                      for p in (out / t).rglob("*") if p.is_file())
        assert left == ([] if old == "moved" else [str(other.relative_to(out))])
        assert (out / "views.sql").exists() and (out / "README.md").exists()
        assert_lake_same(st.con, out, summaries=True)
        other.unlink(missing_ok=True)       # no manifest lists the other collector's
        assert_files_as_listed(st.con, out)
    finally:
        st.close()


def test_the_readme_describes_every_column_and_view():
    """Every column of every lake table (and cycles' local_day) has a unit and meaning,
    every view a line, and the README links nothing of the project."""
    for table in LAKE_TABLES:
        want = [c for c, _ in table_columns(table)] + (["local_day"] if table == "cycles"
                                                       else [])
        assert list(COLUMNS[table]) == want, table
        assert TABLE_ROWS[table]
    assert set(VIEW_ROWS) == set(VIEWS) | {"recommendations"}
    text = readme()
    assert "](" not in text and "docs/" not in text and ".py" not in text
    for table in LAKE_TABLES:
        assert f"### {table}/" in text
        for c in COLUMNS[table]:
            assert f"| {c} |" in text
    for v in VIEW_ROWS:
        assert f"| {v} |" in text
