"""``fleet-collector sql`` scripts and its interactive shell, with the duckdb CLI's
habits: several statements in one call (split by DuckDB's own parser), and dot
commands at the start of a line (.tables, .schema, .mode, .maxrows, .help, .quit).

Each statement is one read-only query, run and checked as a single query is (the
guard, the tenant, the running collector: collector/query/). In a script (the query
argument, -c, or standard input) the first failing statement ends the run with its
error (exit 2), after the results of those before it; in the shell it is said and the
shell goes on.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Any, TextIO

import duckdb

from collector.cli.common import left_out_text
from collector.cli.sql_output import MODES, STREAMED, print_rows
from collector.query.guard import QueryError, one_line
from collector.query.remote import TABLE_ROWS
from shared import duck
from shared.errors import UsageError

__all__ = ["Session", "statements", "script_parts", "run_script", "shell", "DOT_HELP",
           "SCRIPT_MAX"]

#: the largest script read from standard input
SCRIPT_MAX = 16 << 20

DOT_HELP = """\
.tables [PATTERN]   the tables and views (names LIKE PATTERN)
.schema [NAME]      the CREATE statements of every table and view, or of NAME
.mode [MODE]        print results as table, line, csv, json or markdown (no MODE: say which)
.maxrows [N]        print at most N rows of a result (0: the mode's default)
.help               this list
.quit, .exit        leave the shell (Ctrl-D too)
Statements end with ';'. Every statement is a read-only query."""

#: opens a query's rows: (sql, max rows or None) -> a context manager of Rows
Opener = Callable[[str, "int | None"], AbstractContextManager[Any]]


@dataclass
class Session:
    """Where a script's statements go and how their results are printed."""

    open_rows: Opener
    mode: str = "table"
    max_rows: int | None = None       # --max-rows / .maxrows (None: the mode's default)
    out: TextIO = sys.stdout
    err: TextIO = sys.stderr
    width: int | None = None          # the table's width (a terminal's), None: as wide
    printed: int = 0                  # results printed so far

    def cap(self) -> int | None:
        if self.max_rows is not None:
            return self.max_rows
        return None if self.mode in STREAMED else TABLE_ROWS


_PARSER: duckdb.DuckDBPyConnection | None = None


def statements(sql: str) -> list[str]:
    """The statements of ``sql``, as DuckDB's parser splits them."""
    global _PARSER
    if _PARSER is None:
        _PARSER = duck.connect()
    try:
        return [s.query.strip().removesuffix(";").rstrip()
                for s in _PARSER.extract_statements(sql)]
    except duckdb.Error as e:
        raise QueryError(f"cannot parse: {one_line(e)}") from None


def script_parts(text: str) -> Iterator[tuple[str, str]]:
    """("dot", command line) and ("sql", statements) in the order written: a line is a
    dot command when it starts with '.' where no statement is left open."""
    buf: list[str] = []
    for line in text.splitlines():
        pending = "\n".join(buf).strip()
        if line.lstrip().startswith(".") and (not pending or pending.endswith(";")):
            if pending:
                yield "sql", pending
            buf = []
            yield "dot", line.strip()
        else:
            buf.append(line)
    rest = "\n".join(buf).strip()
    if rest:
        yield "sql", rest


def _run_one(s: Session, sql: str) -> None:
    cap = s.cap()
    with s.open_rows(sql, cap) as rows:
        if s.printed and s.mode != "json":      # results apart (JSON Lines run on)
            s.out.write("\n")
        print_rows(rows, s.mode, s.out, s.width)
        s.out.flush()
        s.printed += 1
    if rows.left_out:
        print(f"note: {rows.shown} rows shown, {left_out_text(rows.left_out, rows.exact)} "
              + (f"(--max-rows {cap})" if s.max_rows is not None else
                 f"(the table shows at most {cap}: raise it with --max-rows N, or give "
                 "--csv or --json for all)"), file=s.err)


def _quoted(text: str) -> str:
    return "'" + text.replace("'", "''") + "'"


def _mode(s: Session, arg: str) -> None:
    if not arg:
        print(s.mode, file=s.out)
    elif arg not in MODES:
        raise UsageError(f".mode {arg}: expected one of {', '.join(MODES)}")
    else:
        s.mode = arg


def _maxrows(s: Session, arg: str) -> None:
    if not arg:
        print(s.cap() or "all", file=s.out)
    elif not arg.isdigit():
        raise UsageError(f".maxrows {arg}: give a whole number (0: the mode's default)")
    else:
        s.max_rows = int(arg) or None


def _tables(s: Session, arg: str) -> None:
    like = f" AND table_name LIKE {_quoted(arg)}" if arg else ""
    _run_one(s, "SELECT DISTINCT table_name AS name, lower(table_type) AS type FROM "
                "information_schema.tables WHERE table_schema NOT IN "
                f"('information_schema', 'pg_catalog'){like} ORDER BY 1")


def _schema(s: Session, arg: str) -> None:
    which = f" WHERE name = {_quoted(arg)}" if arg else ""
    sql = ("SELECT sql FROM (SELECT table_name AS name, sql FROM duckdb_tables() "
           "UNION ALL SELECT view_name, sql FROM duckdb_views() WHERE NOT internal)"
           f"{which} ORDER BY name")
    with s.open_rows(sql, None) as rows:
        found = [r[0] for part in rows.chunks() for r in part]
    if arg and not found:
        raise UsageError(f".schema {arg}: no such table or view (.tables lists them)")
    for text in found:
        print(text.rstrip().rstrip(";") + ";", file=s.out)


def _help(s: Session, arg: str) -> None:
    print(DOT_HELP, file=s.out)


_DOTS: dict[str, Callable[[Session, str], None]] = {
    ".mode": _mode, ".maxrows": _maxrows, ".tables": _tables, ".schema": _schema,
    ".help": _help}


def dot(s: Session, line: str) -> bool:
    """Run one dot command; False when it asks to leave."""
    name, _, arg = line.partition(" ")
    if name in (".quit", ".exit", ".q"):
        return False
    if name not in _DOTS:
        raise UsageError(f"unknown command {name} (.help lists them)")
    _DOTS[name](s, arg.strip())
    return True


def run_script(s: Session, text: str) -> bool:
    """Every part of ``text`` in order; the first error raises. False when a .quit
    asked to leave."""
    for kind, part in script_parts(text):
        if kind == "dot":
            if not dot(s, part):
                return False
            continue
        for stmt in statements(part):
            _run_one(s, stmt)
    return True


def shell(s: Session, where: str, read: Callable[[str], str] = input) -> int:
    """The interactive shell on a terminal: statements end with ';'; an error is said
    and the shell goes on; Ctrl-C drops the statement being typed; Ctrl-D leaves."""
    try:
        import readline  # noqa: F401  (line editing and history for input())
    except ImportError:       # pragma: no cover (every Linux Python has it)
        pass
    print(f"fleet-collector sql on {where}: read-only queries ending with ';', "
          ".help for the commands, Ctrl-D to leave", file=s.err)
    buf: list[str] = []
    while True:
        try:
            line = read("sql> " if not buf else " ..> ")
        except EOFError:
            print(file=s.err)
            return 0
        except KeyboardInterrupt:
            print(file=s.err)
            buf = []
            continue
        buf.append(line)
        text = "\n".join(buf).strip()
        starts_dot = len(buf) == 1 and text.startswith(".")
        if text and not starts_dot and not text.endswith(";"):
            continue
        buf = []
        try:
            if text and not run_script(s, text):
                return 0
        except (QueryError, UsageError) as e:
            print(f"error: {e}", file=s.err)
        except KeyboardInterrupt:
            print("interrupted", file=s.err)
