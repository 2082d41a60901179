"""The pages of ``fleet-collector web`` (collector/publish/web.py) as HTML: every value
and name escaped (html.escape), one inline style sheet allowed by its hash in the
Content-Security-Policy, no script, no resource from anywhere else."""

from __future__ import annotations

import base64
import hashlib
from collections.abc import Sequence
from html import escape
from typing import Any
from urllib.parse import quote, urlencode

from collector.cli.common import cell, left_out_text, numeric

__all__ = ["CSP", "document", "result_table", "index_body", "rows_body", "query_body",
           "error_body", "relation_url", "query_url"]

_CSS = """\
body{font:15px/1.45 system-ui,sans-serif;margin:1.2em 2em;color:#1b1b1b;background:#fff}
header{display:flex;gap:1.5em;align-items:baseline;border-bottom:1px solid #ccc;
margin-bottom:1em;padding-bottom:.4em}
header a{font-weight:600}
h1{font-size:1.35em;margin:.2em 0 .6em}
.where{color:#555}
table{border-collapse:collapse;margin:.6em 0}
th,td{border:1px solid #d4d4d4;padding:.2em .55em;vertical-align:top;text-align:left}
th{background:#f1f3f5;position:sticky;top:0}
td{white-space:nowrap}
td.long,td.cols{white-space:normal;min-width:24em}
td.num{text-align:right;font-variant-numeric:tabular-nums}
.scroll{overflow-x:auto;max-width:100%}
td.null{color:#999;font-style:italic}
tr:nth-child(even) td{background:#fafafa}
.cols{color:#444;font-size:.92em}
.cols i{color:#888;font-style:normal}
.note{color:#555}
.error{color:#a00000;background:#fff2f2;border:1px solid #e8b4b4;padding:.5em .8em;
white-space:pre-wrap}
textarea{width:100%;max-width:60em;font:14px/1.4 ui-monospace,monospace;box-sizing:border-box}
nav.pages{margin:.6em 0;display:flex;gap:1.2em}
"""

#: the Content-Security-Policy of every page: the inline style sheet above by its hash,
#: nothing else (no script, no frame, forms only to this server)
CSP = ("default-src 'none'; style-src 'sha256-"
       + base64.b64encode(hashlib.sha256(_CSS.encode()).digest()).decode()
       + "'; form-action 'self'; base-uri 'none'; frame-ancestors 'none'")


def relation_url(kind: str, name: str, page: int = 1) -> str:
    url = f"/{'view' if kind == 'view' else 'table'}/{quote(name, safe='')}"
    return url if page == 1 else f"{url}?page={page}"


def query_url(sql: str, fmt: str = "") -> str:
    return f"/query{'.' + fmt if fmt else ''}?{urlencode({'sql': sql})}"


def document(title: str, where: str, body: str, sql: str = "", box_first: bool = False) -> str:
    """A whole page: the header (the index, what is served), ``body`` and the query box
    (above it with ``box_first``)."""
    box = _query_box(sql)
    return (f"<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width\">"
            f"<title>{escape(title)} - fleet-collector web</title>"
            f"<style>{_CSS}</style></head><body>\n"
            f"<header><a href=\"/\">tables and views</a>"
            f"<a href=\"/query\">query</a>"
            f"<span class=\"where\">{escape(where)}, read-only</span></header>\n"
            f"<h1>{escape(title)}</h1>\n"
            + (f"{box}{body}\n" if box_first else f"{body}\n{box}") + "</body></html>\n")


def _query_box(sql: str) -> str:
    return ("<form action=\"/query\" method=\"get\"><p><label for=\"sql\">A read-only query "
            "(one SELECT, WITH, FROM-first, VALUES or EXPLAIN):</label><br>"
            f"<textarea id=\"sql\" name=\"sql\" rows=\"5\">{escape(sql)}</textarea><br>"
            "<button type=\"submit\">Run</button></p></form>\n")


#: characters past which a cell's text wraps (shorter ones, times and ids, stay on a line)
_WRAP = 40


def _cell(v: Any, num: bool) -> str:
    if v is None:
        return "<td class=\"null\">NULL</td>"
    text = cell(v)
    kind = " class=\"num\"" if num else " class=\"long\"" if len(text) > _WRAP else ""
    return f"<td{kind}>{escape(text)}</td>"


def result_table(columns: Sequence[str], types: Sequence[str],
                 rows: Sequence[Sequence[Any]]) -> str:
    """Rows as an HTML table, numbers aligned right, NULL set apart."""
    right = numeric(types)
    head = "".join(f"<th title=\"{escape(t)}\">{escape(c)}</th>"
                   for c, t in zip(columns, types, strict=True))
    body = "\n".join("<tr>" + "".join(_cell(v, n) for v, n in zip(r, right, strict=True))
                     + "</tr>" for r in rows)
    return (f"<div class=\"scroll\"><table><thead><tr>{head}</tr></thead><tbody>\n{body}"
            "\n</tbody></table></div>")


def index_body(relations: Sequence[Any], counts_error: str | None) -> str:
    """The tables and views: name (a link to its rows), kind, rows, columns."""
    trs = []
    for r in relations:
        n = "?" if r.rows is None else f"{r.rows:,}"
        cols = ", ".join(f"{escape(c)} <i>{escape(t.lower())}</i>" for c, t in r.columns)
        trs.append(f"<tr><td><a href=\"{escape(relation_url(r.kind, r.name))}\">"
                   f"{escape(r.name)}</a></td><td>{escape(r.kind)}</td>"
                   f"<td class=\"num\">{n}</td><td class=\"cols\">{cols}</td></tr>")
    note = (f"<p class=\"error\">rows not counted: {escape(counts_error)}</p>"
            if counts_error else "")
    views = sum(r.kind == "view" for r in relations)
    return (f"<p class=\"note\">{len(relations) - views} tables and {views} views; a "
            "view's page lists its rows sorted by every column, a table's in the order "
            f"stored.</p>{note}\n<table><thead><tr><th>name</th><th>kind</th><th>rows</th>"
            "<th>columns</th></tr></thead><tbody>\n" + "\n".join(trs)
            + "\n</tbody></table>")


def rows_body(kind: str, name: str, page: int, size: int, columns: Sequence[str],
              types: Sequence[str], rows: Sequence[Sequence[Any]], left_out: int,
              exact: bool, sql: str) -> str:
    """One page of a table's or view's rows, with links to the pages beside it."""
    first = (page - 1) * size
    total = first + len(rows) + left_out
    links = []
    if rows:
        span = (f"rows {first + 1:,} to {first + len(rows):,} of "
                f"{'' if exact else 'at least '}{total:,}")
        if page > 1:
            links.append(f"<a href=\"{escape(relation_url(kind, name, page - 1))}\">"
                         f"previous {size}</a>")
    else:                   # past the end: how far it goes is not known from here
        span = f"no rows on page {page}: there are fewer than {first + 1:,}"
        if page > 1:
            links.append(f"<a href=\"{escape(relation_url(kind, name))}\">first page</a>")
    if left_out:
        links.append(f"<a href=\"{escape(relation_url(kind, name, page + 1))}\">next "
                     f"{size}</a>")
    links.append(f"<a href=\"{escape(query_url(sql, 'csv'))}\">every row as CSV</a>")
    links.append(f"<a href=\"{escape(query_url(sql, 'json'))}\">as JSON</a>")
    nav = f"<nav class=\"pages\">{''.join(links)}</nav>"
    return (f"<p class=\"note\">{escape(kind)}, {span}</p>\n{nav}\n"
            f"{result_table(columns, types, rows)}\n{nav}")


def query_body(sql: str, columns: Sequence[str], types: Sequence[str],
               rows: Sequence[Sequence[Any]], left_out: int, exact: bool) -> str:
    """A query's result: its rows, how many were left out, the downloads."""
    n = len(rows)
    more = (f"; {escape(left_out_text(left_out, exact))} (the downloads have every row)"
            if left_out else "")
    return (f"<p class=\"note\">{n:,} row{'s' if n != 1 else ''}{more}. Download: "
            f"<a href=\"{escape(query_url(sql, 'csv'))}\">CSV</a>, "
            f"<a href=\"{escape(query_url(sql, 'json'))}\">JSON</a></p>\n"
            + result_table(columns, types, rows))


def error_body(message: str) -> str:
    return f"<p class=\"error\">error: {escape(message)}</p>"
