"""``fleet-collector web``: the tables and views browsable and queryable read-only in a
browser, as datasette gives a SQLite file.

Pages (GET or HEAD; every other method 405):

- ``/``: the tables and views, with their row counts and columns;
- ``/table/NAME``, ``/view/NAME`` (``?page=K``): PAGE_ROWS rows a page, a view's
  sorted by every column (so the pages stay put), a table's in the order stored;
- ``/query?sql=...``: a query's first RESULT_ROWS rows as a table, ``/query.csv`` and
  ``/query.json`` every row as a download (streamed in chunks; an answer that breaks
  off ends without the chunked encoding's last chunk, so a client sees it incomplete).

Every query, the pages' own included, runs as ``fleet-collector sql`` runs it
(collector/query/run.py ``open_rows``, the lake's ``lake_rows``): the read-only guard,
the tenant copy of ``--customer`` or ``--cert``, the time and memory caps, the running
collector that holds the file. Names in the URLs are checked against the catalog the
same queries list, never put into SQL unchecked. A connection lasts at most its
deadline; at most MAX_CONNECTIONS are served at once (collector/publish/httpd.py).
Bound to loopback, only a Host header naming loopback is answered (a page of another
site cannot read these pages by pointing its own name at 127.0.0.1).
"""

from __future__ import annotations

import csv
import io
import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

from collector.publish import web_html as html
from collector.publish.httpd import (
    BoundedServer,
    DeadlineHandler,
    is_loopback_host,
    serve_until,
)
from collector.publish.lake_read import lake_rows
from collector.query.guard import QueryError
from collector.query.run import open_rows
from shared.errors import UsageError

__all__ = ["Source", "Relation", "catalog", "row_counts", "WebServer", "serve_web",
           "PAGE_ROWS", "RESULT_ROWS", "MAX_CONNECTIONS", "CATALOG_TTL", "COUNT_FOR"]

log = logging.getLogger(__name__)

#: rows on a table's or view's page
PAGE_ROWS = 100
#: rows of a query's result shown as a table (the downloads have them all)
RESULT_ROWS = 1000
#: connections served at once (each may hold a query; the office box has few cores)
MAX_CONNECTIONS = 8
#: s the list of tables and views is kept before it is asked again
CATALOG_TTL = 10.0
#: s the rows after a page or a shown result are counted (past that: "at least")
COUNT_FOR = 1.0
#: s a connection may last beyond the query's --timeout (to write its answer)
WRITE_MARGIN = 10.0
#: s a certificate's query is asked again while the collector still says "busy"
BUSY_WAIT = 3.0

_CATALOG_SQL = """\
SELECT t.table_catalog, t.table_name, lower(t.table_type), c.column_name, c.data_type
FROM information_schema.tables t JOIN information_schema.columns c
  USING (table_catalog, table_schema, table_name)
WHERE t.table_schema NOT IN ('information_schema', 'pg_catalog')
ORDER BY t.table_name, t.table_catalog, c.ordinal_position"""


@dataclass(frozen=True)
class Source:
    """Where the queries go, as ``fleet-collector sql`` takes them: the database file
    (or the running collector holding it) or the lake; one customer's rows only with
    ``customer`` or a customer's office ``cert``."""

    db: str | None = None
    lake: str | None = None
    customer: str | None = None
    cert: str | None = None
    timeout: float = 30.0

    #: a certificate's queries one at a time (the collector answers a customer's office
    #: one query at a time and refuses the next as busy)
    one_at_a_time: threading.Lock = field(default_factory=threading.Lock, compare=False,
                                          repr=False)

    def rows(self, sql: str, max_rows: int | None,
             count_for: float = COUNT_FOR) -> AbstractContextManager[Any]:
        """A read-only query's rows (collector.query.rows.Rows or its remote twin)."""
        if self.cert is not None:
            return self._in_turn(sql, max_rows, count_for)
        return self._open(sql, max_rows, count_for)

    def _open(self, sql: str, max_rows: int | None,
              count_for: float) -> AbstractContextManager[Any]:
        if self.lake is not None:
            return lake_rows(self.lake, sql, max_rows, self.timeout, self.customer,
                             count_for)
        assert self.db is not None
        return open_rows(self.db, sql, max_rows, self.timeout, self.customer, count_for,
                         cert=self.cert)

    @contextmanager
    def _in_turn(self, sql: str, max_rows: int | None, count_for: float) -> Iterator[Any]:
        """The query once the one before it has ended, here and at the collector (which
        lets the customer go a moment after its last rows: "busy" is asked again for up
        to BUSY_WAIT s)."""
        if not self.one_at_a_time.acquire(timeout=self.timeout):
            raise QueryError(f"busy: this certificate's queries run one at a time and the "
                             f"one before did not end within {self.timeout:g} s")
        try:
            with ExitStack() as stack:
                end = time.monotonic() + BUSY_WAIT
                while True:
                    try:
                        rows = stack.enter_context(self._open(sql, max_rows, count_for))
                        break
                    except QueryError as e:
                        if not str(e).startswith("busy: a query of customer") or \
                                time.monotonic() >= end:
                            raise
                        time.sleep(0.1)
                yield rows
        finally:
            self.one_at_a_time.release()

    def where(self) -> str:
        """What is served, for the pages' header (the file's name, not its path)."""
        name = Path(self.lake if self.lake is not None else self.db or "").name
        who = (f"customer {self.customer}" if self.customer else
               "a customer's certificate" if self.cert else "every customer")
        return f"{'lake ' if self.lake is not None else ''}{name}, {who}"


@dataclass
class Relation:
    """A table or view: its name, ``kind`` ('table' or 'view'), its (column, type)
    pairs and its row count (None: not counted)."""

    name: str
    kind: str
    columns: list[tuple[str, str]]
    rows: int | None = None


def _all(src: Source, sql: str) -> list[list[Any]]:
    with src.rows(sql, None, 0.0) as rows:
        return [r for part in rows.chunks() for r in part]


def catalog(src: Source) -> list[Relation]:
    """The tables and views a query of ``src`` sees, by name; a temporary view (this
    release's definition over an older file) in place of the stored one it shadows."""
    out: dict[str, Relation] = {}
    chosen: dict[str, str] = {}
    for cat, name, kind, col, typ in _all(src, _CATALOG_SQL):
        if name in chosen and chosen[name] != cat and cat != "temp":
            continue                              # the temp one was chosen
        if name not in chosen or (cat == "temp" and chosen[name] != "temp"):
            chosen[name] = cat
            out[name] = Relation(name, "view" if kind == "view" else "table", [])
        out[name].columns.append((col, typ))
    return sorted(out.values(), key=lambda r: (r.kind != "table", r.name))


def _ident(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def row_counts(src: Source, relations: list[Relation]) -> None:
    """Each relation's row count, in one query (one tenant copy); QueryError if it fails."""
    if not relations:
        return
    sql = " UNION ALL ".join(f"SELECT {i} AS i, count(*) AS n FROM {_ident(r.name)}"
                             for i, r in enumerate(relations))
    for i, n in _all(src, sql):
        relations[int(i)].rows = int(n)


def page_sql(rel: Relation, page: int, size: int | None = None) -> str:
    """The rows of page ``page`` (from 1, ``size`` rows a page, default PAGE_ROWS) on: a
    view's sorted by every column, a table's in the order stored; the rows after the
    page are counted, not kept."""
    size = PAGE_ROWS if size is None else size
    order = " ORDER BY ALL" if rel.kind == "view" else ""
    offset = f" OFFSET {(page - 1) * size}" if page > 1 else ""
    return f"SELECT * FROM {_ident(rel.name)}{order}{offset}"


class WebServer(BoundedServer):
    def __init__(self, addr: tuple[str, int], src: Source,
                 max_connections: int = MAX_CONNECTIONS,
                 deadline: float | None = None) -> None:
        super().__init__(addr, _Handler, max_connections,
                         src.timeout + WRITE_MARGIN if deadline is None else deadline)
        self.src = src
        self.loopback = is_loopback_host(str(addr[0]))
        self._lock = threading.Lock()
        self._catalog: list[Relation] = []
        self._at = -CATALOG_TTL

    def catalog(self) -> list[Relation]:
        """The tables and views, asked again when older than CATALOG_TTL seconds (a
        copy: the index adds its counts)."""
        with self._lock:
            if time.monotonic() - self._at >= CATALOG_TTL:
                self._catalog = catalog(self.src)
                self._at = time.monotonic()
            return [Relation(r.name, r.kind, r.columns) for r in self._catalog]


class _Handler(DeadlineHandler):
    server: WebServer
    server_version = "fleet-collector-web/1"
    # HTTP/1.1 for the downloads' chunked encoding; every answer closes its connection
    protocol_version = "HTTP/1.1"

    def do_GET(self) -> None:  # noqa: N802  (http.server's names)
        self.close_connection = True
        if not self._host_ok():
            return self._text(421, "this server answers requests for its own address "
                                   f"only ({self.server.own_host()})")
        url = urlsplit(self.path)
        try:
            query = parse_qs(url.query, max_num_fields=8)
        except ValueError:
            return self._text(400, "more than 8 fields in the query string")
        try:
            route = self._route(url.path)
            if route is None:
                return self._page(404, "not found", html.error_body(
                    f"no page {unquote(url.path)}: the tables and views are at /"))
            route(query)
        except (QueryError, UsageError, OSError) as e:
            log.info("%s: %s", self.path[:200], e)
            self._page(400, "refused", html.error_body(str(e)),
                       (query.get("sql") or [""])[0], box_first=url.path == "/query")
        except Exception:      # a fault of this server: said, with its trace in the log
            log.exception("%s: internal error", self.path[:200])
            self._text(500, "internal error (the server's log has it)")

    do_HEAD = do_GET

    def _host_ok(self) -> bool:
        """Bound to loopback: only a Host naming loopback (DNS rebinding)."""
        if not self.server.loopback:
            return True
        host = self.headers.get("Host", "")
        name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
        return bool(host) and is_loopback_host(name)

    def _route(self, path: str) -> Callable[[dict[str, list[str]]], None] | None:
        if path in ("/", ""):
            return self._index
        if path == "/query":
            return self._query
        if path in ("/query.csv", "/query.json"):
            return lambda q: self._download(q, path.rsplit(".", 1)[1])
        for prefix in ("/table/", "/view/"):
            if path.startswith(prefix) and len(path) > len(prefix):
                name = unquote(path[len(prefix):])
                return lambda q: self._relation(name, q)
        return None

    # -- the pages -------------------------------------------------------------------

    def _index(self, query: dict[str, list[str]]) -> None:
        rels = self.server.catalog()
        err = None
        try:
            row_counts(self.server.src, rels)
        except (QueryError, UsageError) as e:
            err = str(e)
        self._page(200, "tables and views", html.index_body(rels, err))

    def _relation(self, name: str, query: dict[str, list[str]]) -> None:
        rel = next((r for r in self.server.catalog() if r.name == name), None)
        if rel is None:
            return self._page(404, "not found", html.error_body(
                f"no table or view {name}: / lists them"))
        text = (query.get("page") or ["1"])[0]
        if not text.isdigit() or not 1 <= int(text) <= 10**9:
            return self._page(400, "refused", html.error_body(
                f"page {text}: give a whole number from 1"))
        page = int(text)
        with self.server.src.rows(page_sql(rel, page), PAGE_ROWS) as rows:
            got = [r for part in rows.chunks() for r in part]
            body = html.rows_body(rel.kind, rel.name, page, PAGE_ROWS, rows.columns,
                                  rows.types, got, rows.left_out, rows.exact,
                                  page_sql(rel, 1))
        self._page(200, rel.name, body, page_sql(rel, 1))

    def _sql(self, query: dict[str, list[str]]) -> str:
        sql = (query.get("sql") or [""])[0]
        if not sql.strip():
            raise UsageError("no query: write one in the box")
        return sql

    def _query(self, query: dict[str, list[str]]) -> None:
        if not (query.get("sql") or [""])[0].strip():
            return self._page(200, "query", "<p class=\"note\">Every query is read-only; "
                              "the result shows its first rows, the downloads all.</p>",
                              box_first=True)
        sql = self._sql(query)
        with self.server.src.rows(sql, RESULT_ROWS) as rows:
            got = [r for part in rows.chunks() for r in part]
            body = html.query_body(sql, rows.columns, rows.types, got, rows.left_out,
                                   rows.exact)
        self._page(200, "query", body, sql, box_first=True)

    def _download(self, query: dict[str, list[str]], fmt: str) -> None:
        """Every row, written chunk by chunk as it is read (chunked encoding); an
        answer that breaks off ends without the last chunk, so the client sees it
        incomplete (the status, sent first, cannot say so)."""
        sql = self._sql(query)
        with self.server.src.rows(sql, None, 0.0) as rows:
            self.send_response(200)
            self.send_header("Content-Type", "text/csv; charset=utf-8" if fmt == "csv"
                             else "application/json")
            self.send_header("Content-Disposition", f"attachment; filename=query.{fmt}")
            self.send_header("Transfer-Encoding", "chunked")
            self._common_headers()
            self.end_headers()
            if self.command == "HEAD":
                return
            try:
                for data in (_csv if fmt == "csv" else _json)(rows):
                    if data:                         # (an empty chunk would end it)
                        b = data.encode()
                        self.wfile.write(f"{len(b):x}\r\n".encode() + b + b"\r\n")
            except (QueryError, UsageError) as e:
                log.warning("%s: the download broke off: %s", self.path[:200], e)
                return
            self.wfile.write(b"0\r\n\r\n")             # the last chunk: complete

    # -- answering -------------------------------------------------------------------

    def _common_headers(self) -> None:
        self.send_header("Content-Security-Policy", html.CSP)
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")

    def _send(self, code: int, data: bytes, ctype: str) -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(data)))
        self._common_headers()
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(data)

    def _page(self, code: int, title: str, body: str, sql: str = "",
              box_first: bool = False) -> None:
        doc = html.document(title, self.server.src.where(), body, sql, box_first)
        self._send(code, doc.encode(), "text/html; charset=utf-8")

    def _text(self, code: int, text: str) -> None:
        self._send(code, (text + "\n").encode(), "text/plain; charset=utf-8")

    def log_message(self, fmt: str, *args: Any) -> None:
        log.info("%s %s", self.address_string(), fmt % args)


def _csv(rows: Any) -> Iterator[str]:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(rows.columns)
    for part in rows.chunks():
        w.writerows(part)
        yield buf.getvalue()
        buf.seek(0)
        buf.truncate()
    if buf.getvalue():
        yield buf.getvalue()


def _json(rows: Any) -> Iterator[str]:
    """A JSON array of one object per row."""
    first = True
    for part in rows.chunks():
        objs = ",\n".join(json.dumps(dict(zip(rows.columns, r, strict=True))) for r in part)
        if objs:
            yield ("[\n" if first else ",\n") + objs
            first = False
    yield "[]\n" if first else "\n]\n"


def serve_web(src: Source, host: str, port: int, stop: threading.Event,
              ready: Callable[[str], None] | None = None) -> None:
    """Serve ``src``'s tables and views read-only at http://HOST:PORT/ until ``stop`` is
    set. The catalog is read first, so a database or customer that cannot be queried
    fails here (QueryError, UsageError) before anything is served."""
    srv = WebServer((host, port), src)
    try:
        srv.catalog()
    except BaseException:
        srv.server_close()
        raise
    if not srv.loopback:
        log.warning("serving %s without authentication on %s: anyone who can reach it "
                    "reads what these pages show", src.where(), host)
    url = f"http://{srv.own_host()}/"
    log.info("serving %s read-only at %s", src.where(), url)
    if ready is not None:
        ready(url)
    serve_until(srv, stop, "web-http")
    log.info("web server stopped")
