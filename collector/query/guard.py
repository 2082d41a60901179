"""The read-only guard: which statements a query may be.

This is the first of three walls: the SQL face also runs each query in a read-only
transaction (collector.query.rows.Rows), on a database whose file access is off
(collector.store.db.Store.confine).
"""

from __future__ import annotations

import json
import re

import duckdb

__all__ = ["QueryError", "ReadOnlyError", "check_read_only", "one_line"]

_AT_LINE = re.compile(r"LINE (\d+): (.*)")


def one_line(e: object) -> str:
    """DuckDB's message in one line: its "LINE n: ..." and caret lines as (line n,
    column c: ...)."""
    lines = [ln.rstrip() for ln in str(e).splitlines() if ln.strip()]
    out, where = [], ""
    for i, ln in enumerate(lines):
        m = _AT_LINE.match(ln)
        if m and not where:
            nxt = lines[i + 1] if i + 1 < len(lines) else ""
            col = len(nxt) - len(nxt.lstrip()) - (len(ln) - len(m.group(2))) + 1
            cut = m.group(2).startswith("...")       # DuckDB shortened it: no column
            where = f" (line {m.group(1)}" + (f", column {col}" if "^" in nxt and col > 0
                                              and not cut else "") + f": {m.group(2).strip()})"
        elif not m and set(ln.strip()) != {"^"}:
            out.append(ln.strip())
    return " ".join(out) + where


class QueryError(ValueError):
    """A query that cannot run or stopped: its message is for the user."""


class ReadOnlyError(QueryError):
    """A statement that would write, or is not a query."""


_LEADING_COMMENT = re.compile(r"\s*(--[^\n]*(\n|$)|/\*.*?\*/)", re.S)
_EXPLAIN = re.compile(r"\s*EXPLAIN\b(\s+(?P<analyze>ANALY[SZ]E)\b)?\s*(\([^()]*\))?", re.I)


def _explained(text: str) -> tuple[str, bool] | None:
    """The statement an EXPLAIN statement explains and whether it is EXPLAIN ANALYZE,
    or None if it cannot be told."""
    while m := _LEADING_COMMENT.match(text):
        text = text[m.end():]
    m = _EXPLAIN.match(text)
    return (text[m.end():], m.group("analyze") is not None) if m else None


def check_read_only(con: duckdb.DuckDBPyConnection, sql: str) -> None:
    """One query: a SELECT (WITH ... SELECT, FROM-first and VALUES included), or EXPLAIN
    of one. Refused: more than one statement, EXPLAIN ANALYZE (it runs what it explains),
    and every other statement type (PRAGMA, COPY, ATTACH, SET, CALL, writes, DDL...).
    This is the first of three walls: the SQL face also runs each query in a read-only
    transaction, on a database whose file access is off (Store.confine)."""
    try:
        stmts = con.extract_statements(sql)
    except duckdb.Error as e:
        raise ReadOnlyError(f"cannot parse: {one_line(e)}") from None
    if not stmts:
        raise ReadOnlyError("no statement")
    if len(stmts) > 1:
        raise ReadOnlyError(f"one statement at a time, not {len(stmts)}")
    s = stmts[0]
    name = str(s.type).rsplit(".", 1)[-1]
    if name == "EXPLAIN":
        inner = _explained(s.query)
        if inner is None:
            raise ReadOnlyError("only EXPLAIN of a query is allowed here")
        if inner[1]:
            raise ReadOnlyError("only queries are allowed here, not EXPLAIN ANALYZE "
                                "(it runs the statement; EXPLAIN without ANALYZE shows "
                                "the plan)")
        try:
            check_read_only(con, inner[0])
        except ReadOnlyError as e:
            raise ReadOnlyError(f"EXPLAIN: {e}") from None
    elif name != "SELECT":
        raise ReadOnlyError(f"only queries are allowed here, not {name}")
    else:
        _check_functions(con, s.query)


#: functions that act rather than read (a checkpoint, logging, profiling, resources) or
#: run SQL of their own from a string, or scan the server's Python objects: refused
#: anywhere in a query, whatever the walls behind would make of them
SIDE_EFFECTS = frozenset({
    "checkpoint", "force_checkpoint", "enable_logging", "disable_logging",
    "truncate_duckdb_logs", "enable_profiling", "disable_profiling", "query", "query_table",
    "json_execute_serialized_sql", "register_external_resource",
    "register_external_resource_type", "create_external_resource",
    "deregister_external_resource", "destroy_external_resource", "add_grammar_extension",
    "remove_grammar_extension", "arrow_scan", "arrow_scan_dumb", "python_arrow_scan",
    "pandas_scan", "python_map_function"})


def _function_names(tree: object, out: set[str]) -> set[str]:
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, dict):
            name = node.get("function_name")
            if isinstance(name, str):
                out.add(name.lower())
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    return out


def _check_functions(con: duckdb.DuckDBPyConnection, sql: str) -> None:
    """Refuse a query that calls a function of SIDE_EFFECTS (table or scalar, at any
    depth), read from DuckDB's own parse tree of it."""
    try:
        tree = con.execute("SELECT json_serialize_sql(?)", [sql]).fetchall()
        parsed = json.loads(tree[0][0]) if tree else {}
    except (duckdb.Error, ValueError) as e:
        raise ReadOnlyError(f"cannot check the query: {one_line(e)}") from None
    if parsed.get("error"):
        raise ReadOnlyError(f"cannot check the query: {parsed.get('error_message', '')}")
    bad = sorted(_function_names(parsed, set()) & SIDE_EFFECTS)
    if bad:
        raise ReadOnlyError(f"only queries that read are allowed here: {bad[0]}() acts")

