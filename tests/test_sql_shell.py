"""``fleet-collector sql`` with the duckdb CLI's habits: several statements, dot
commands, output modes, a table fitted to the terminal, and the interactive shell (on a
real pseudo-terminal)."""

from __future__ import annotations

import fcntl
import os
import pty
import select
import struct
import subprocess
import sys
import termios
import time

import pytest

from collector.cli.sql_output import fit_table
from collector.cli.sql_shell import script_parts, statements
from collector.query.guard import QueryError


def sql(db, *args, stdin=None):
    return subprocess.run([sys.executable, "-m", "collector.cli", "sql", "--db", str(db),
                           *args], capture_output=True, text=True, timeout=60, input=stdin)


@pytest.fixture
def db(tmp_path):
    """A closed fleet file: one machine of customer acme, three cycles."""
    from collector.store.db import Store
    from shared import wire
    from tests.test_rules import cycle
    st = Store(tmp_path / "t.duckdb")
    st.upsert_machine(wire.Hello(wire.SCHEMA_VERSION, "acme", "m1", "L", 6.0, "t"), 0.0)
    st.insert_cycles([("acme", "m1", cycle(i)) for i in range(3)], time.time())
    st.close()
    return tmp_path / "t.duckdb"


def test_statements_split_as_duckdb_parses_them():
    assert statements("SELECT 1; SELECT ';' AS s;\nSELECT 3") == [
        "SELECT 1", "SELECT ';' AS s", "SELECT 3"]
    with pytest.raises(QueryError, match="cannot parse"):
        statements("SELECT (1")


def test_dot_commands_start_lines_where_no_statement_is_open():
    text = ".mode csv\nSELECT 1;\n.tables\nSELECT\n  .5 AS x;\n.mode json\nSELECT 2"
    assert list(script_parts(text)) == [
        ("dot", ".mode csv"), ("sql", "SELECT 1;"), ("dot", ".tables"),
        ("sql", "SELECT\n  .5 AS x;"), ("dot", ".mode json"), ("sql", "SELECT 2")]


def test_a_table_fits_its_width():
    cols = ["id", "name", "note", "a", "b", "c"]
    rows = [["1", "x" * 50, "y" * 80, "10", "20", "30"], ["2", "short", "n", "1", "2", "3"]]
    right = [True, False, False, True, True, True]
    lines, shown = fit_table(cols, rows, right, None)
    assert shown == 6 and max(map(len, lines)) > 140            # as wide as it is
    for width in (80, 60, 40, 25):
        lines, shown = fit_table(cols, rows, right, width)
        assert max(map(len, lines)) <= width, (width, lines)
        assert lines[0].startswith("id")
    lines, shown = fit_table(cols, rows, right, 80)
    assert shown == 6 and "…" in lines[2]                        # cut, all columns kept
    lines, shown = fit_table(cols, rows, right, 25)
    assert shown < 6 and lines[0].rstrip().endswith("…")          # columns left out


def test_several_statements_modes_and_dot_commands(db):
    r = sql(db, "SELECT 1 AS a; SELECT 'two' AS b")
    assert r.returncode == 0 and r.stdout == "a\n-\n1\n(1 row)\n\nb\n---\ntwo\n(1 row)\n"
    r = sql(db, "-c", ".tables machine%")
    assert r.returncode == 0, r.stderr
    listed = {ln.split()[0]: ln.split(None, 1)[1] for ln in r.stdout.splitlines()[2:-1]}
    assert listed["machine_profile"] == "view" and listed["machines"] == "base table"
    assert "cycles" not in listed
    r = sql(db, "-c", ".schema machines")
    assert r.stdout.startswith("CREATE TABLE machines(machine_id VARCHAR") and \
        r.stdout.rstrip().endswith(");")
    r = sql(db, "--line", "SELECT 1 AS a, 'x' AS long_name UNION ALL SELECT 2, NULL")
    assert r.stdout == "        a = 1\nlong_name = x\n\n        a = 2\nlong_name = NULL\n"
    r = sql(db, "--markdown", "SELECT kind, count(*) AS n FROM cycles GROUP BY 1")
    assert r.stdout == "| kind | n |\n| --- | ---: |\n| short_loading | 3 |\n\n(1 row)\n"
    r = sql(db, "--mode", "json", "SELECT 1 AS a; SELECT 2 AS a")
    assert r.stdout == '{"a": 1}\n{"a": 2}\n'
    # a script on standard input, switching modes
    r = sql(db, stdin=".mode csv\nSELECT 1 AS x;\n.mode json\nSELECT 2 AS y;\n")
    assert r.returncode == 0 and r.stdout == 'x\n1\n{"y": 2}\n', r.stderr


def test_a_script_stops_at_its_first_error(db):
    r = sql(db, "SELECT 1 AS a; SELECT * FROM nope; SELECT 3 AS c")
    assert r.returncode == 2 and r.stdout == "a\n-\n1\n(1 row)\n"
    assert r.stderr.count("\n") == 1 and "nope does not exist" in r.stderr
    for bad, needle in ((".bogus", "unknown command .bogus"), (".mode fancy", "expected one"),
                        (".schema nope", "no such table or view"), ("", "no statement")):
        r = sql(db, "-c", bad)
        assert r.returncode == 2 and needle in r.stderr, (bad, r.stderr)
    r = sql(db, "-c", "SELECT 1", "SELECT 2")
    assert r.returncode == 2 and "not both" in r.stderr


class Term:
    """The leader side of a pseudo-terminal: what the program printed, read as it is
    expected (bounded in time)."""

    def __init__(self, fd: int) -> None:
        self.fd, self.buf = fd, b""

    def expect(self, needle: bytes, timeout: float = 20.0) -> bytes:
        """Everything up to and including ``needle``, consumed."""
        end = time.monotonic() + timeout
        while needle not in self.buf:
            left = end - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no {needle!r} in {self.buf[-2000:]!r}")
            if select.select([self.fd], [], [], left)[0]:
                try:
                    chunk = os.read(self.fd, 65536)
                except OSError:
                    chunk = b""
                if not chunk:
                    raise AssertionError(f"closed before {needle!r}: {self.buf[-2000:]!r}")
                self.buf += chunk
        k = self.buf.index(needle) + len(needle)
        got, self.buf = self.buf[:k], self.buf[k:]
        return got

    def send(self, text: bytes) -> None:
        os.write(self.fd, text)


def test_the_interactive_shell_on_a_terminal(db):
    """On an 80-column terminal: the table fits, .mode switches, an error is said and
    the shell goes on, Ctrl-D leaves with exit 0."""
    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    env = {**os.environ, "COLUMNS": "80", "LINES": "24", "TERM": "dumb"}
    p = subprocess.Popen([sys.executable, "-m", "collector.cli", "sql", "--db", str(db)],
                         stdin=follower, stdout=follower, stderr=follower, env=env,
                         close_fds=True)
    os.close(follower)
    term = Term(leader)
    try:
        term.expect(b"sql> ")
        term.send(b"SELECT * FROM machine_profile;\n")
        out = term.expect(b"columns shown").decode()
        table = [ln for ln in out.replace("\r", "").splitlines() if ln.strip()][1:]
        assert table and all(len(ln) <= 80 for ln in table), table
        term.expect(b"sql> ")
        term.send(b".mode line\n")
        term.expect(b"sql> ")
        term.send(b"SELECT 40 +\n")
        term.expect(b" ..> ")                                   # the statement goes on
        term.send(b"  2 AS x;\n")
        term.expect(b"x = 42")
        term.expect(b"sql> ")
        term.send(b"SELECT * FROM nope;\n")
        term.expect(b"does not exist")
        term.expect(b"sql> ")                                   # the shell goes on
        term.send(b"SELECT 7 AS y;\n")
        term.expect(b"y = 7")
        term.expect(b"sql> ")
        term.send(b"\x04")                                      # Ctrl-D
        assert p.wait(20) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
        os.close(leader)
