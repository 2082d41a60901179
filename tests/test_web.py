"""``fleet-collector web``'s pages: the tables and views read-only, every query run as
``fleet-collector sql`` runs it (the guard, the tenant copy), the server bounded in
connections and time. In-process servers on free loopback ports; the command itself and
the browser: tests/test_web_cli.py."""

from __future__ import annotations

import csv
import http.client
import io
import json
import socket
import threading
import time
import urllib.error
import urllib.parse

import pytest

from collector.publish import httpd, web, web_html
from collector.store.db import Store
from tests.webpages import Server, get, q, serving, two_customers


@pytest.fixture
def two_db(tmp_path):
    return two_customers(tmp_path / "two.duckdb")


@pytest.fixture
def serve():
    yield from serving()


# -- the handler ------------------------------------------------------------------------

def test_index_lists_tables_and_views_with_counts_and_columns(two_db, serve):
    s = serve(db=str(two_db))
    code, headers, text = get(s.url + "/")
    assert code == 200 and headers["Content-Type"] == "text/html; charset=utf-8"
    assert '<a href="/table/cycles">cycles</a></td><td>table</td><td class="num">5</td>' \
        in text
    assert '<a href="/view/machine_profile">machine_profile</a></td><td>view</td>' in text
    assert "machine_id <i>varchar</i>" in text
    # a temporary view (this release's) shadows the stored one: each name once
    assert text.count('href="/view/cycle_facts"') == 1
    assert "script" not in text.lower()                     # no JavaScript
    assert "default-src 'none'" in headers["Content-Security-Policy"]


def test_relation_pages_are_paged(two_db, serve, monkeypatch):
    monkeypatch.setattr(web, "PAGE_ROWS", 2)
    s = serve(db=str(two_db))
    code, _, one = get(s.url + "/table/cycles")
    assert code == 200 and "table, rows 1 to 2 of 5" in one
    assert 'href="/table/cycles?page=2">next 2</a>' in one and "previous" not in one
    code, _, three = get(s.url + "/table/cycles?page=3")
    assert code == 200 and "rows 5 to 5 of 5" in three and "next 2" not in three
    assert 'href="/table/cycles?page=2">previous 2</a>' in three
    code, _, past = get(s.url + "/table/cycles?page=9")
    assert code == 200 and "no rows on page 9: there are fewer than 17" in past
    assert "href=\"/table/cycles\">first page</a>" in past
    # a view's rows sorted by every column: the same page twice is the same rows
    code, _, v1 = get(s.url + "/view/cycle_facts?page=2")
    assert code == 200 and v1 == get(s.url + "/view/cycle_facts?page=2")[2]
    for bad in ("0", "x", "-1", "99999999999"):
        code, _, text = get(s.url + f"/table/cycles?page={bad}")
        assert code == 400 and f"page {bad}: give a whole number from 1" in text


def test_only_names_of_the_catalog_are_queried(two_db, serve, tmp_path):
    """A name not listed is 404, never handed to DuckDB (which would read a file of
    that name: FROM "/path/x.csv")."""
    secret = tmp_path / "secret.csv"
    secret.write_text("k\nTOPSECRET\n")
    s = serve(db=str(two_db))
    for path in (f"/table/{urllib.parse.quote(str(secret), safe='')}", "/view/nope",
                 "/table/", "/nothing", "/table/cycles/x"):
        code, _, text = get(s.url + path)
        assert code == 404, path
        assert "TOPSECRET" not in text


def test_query_box_runs_the_sql_command_s_way(two_db, serve):
    s = serve(db=str(two_db))
    code, _, text = get(s.url + q("SELECT machine_id, count(*) AS n FROM cycles "
                                  "GROUP BY 1 ORDER BY 1"))
    assert code == 200 and "2 rows." in text
    assert '<td>b7</td><td class="num">2</td>' in text and '<td>m1</td><td class="num">3</td>' \
        in text
    # the box keeps the query, escaped
    assert "GROUP BY 1 ORDER BY 1</textarea>" in text
    for sql, msg in (("DELETE FROM cycles", "only queries are allowed here, not DELETE"),
                     ("COPY cycles TO 'x.csv'", "only queries are allowed here, not COPY"),
                     ("SELECT 1; SELECT 2", "one statement at a time, not 2"),
                     ("SELECT * FROM nope", "nope does not exist")):
        code, _, text = get(s.url + q(sql))
        assert code == 400 and msg in text, (sql, text[-600:])
    for empty in ("/query", q("   ")):             # the box, nothing run
        code, _, text = get(s.url + empty)
        assert code == 200 and "<textarea" in text and "Every query is read-only" in text
    code, _, text = get(s.url + q(" ", "csv"))
    assert code == 400 and "no query: write one in the box" in text


def test_every_value_and_name_is_escaped(two_db, serve):
    s = serve(db=str(two_db))
    code, _, text = get(s.url + q("""SELECT '<script>alert(1)</script>' AS "<b>x</b>",
                                  '"&' AS y"""))
    assert code == 200
    assert "<script>" not in text and "<b>x</b>" not in text
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in text and "&lt;b&gt;x&lt;/b&gt;" in text
    assert "&quot;&amp;" in text
    code, _, text = get(s.url + q("SELECT '</textarea><script>' AS z FROM nope"))
    assert code == 400 and "</textarea><script>" not in text


def test_downloads_have_every_row(two_db, serve, monkeypatch):
    monkeypatch.setattr(web, "RESULT_ROWS", 2)
    s = serve(db=str(two_db))
    sql = "SELECT machine_id, seq, load FROM cycles ORDER BY machine_id, seq"
    code, _, text = get(s.url + q(sql))
    assert code == 200 and "2 rows; 3 more rows left out (the downloads have every row)" \
        in text
    code, headers, body = get(s.url + q(sql, "csv"))
    assert code == 200 and headers["Content-Type"] == "text/csv; charset=utf-8"
    assert headers["Content-Disposition"] == "attachment; filename=query.csv"
    assert headers["Transfer-Encoding"] == "chunked"
    got = list(csv.reader(io.StringIO(body)))
    assert got[0] == ["machine_id", "seq", "load"] and len(got) == 6
    assert got[1] == ["b7", "0", "5.0"]
    code, headers, body = get(s.url + q(sql, "json"))
    assert code == 200 and headers["Content-Type"] == "application/json"
    assert json.loads(body)[-1] == {"machine_id": "m1", "seq": 2, "load": 5.0}
    code, _, body = get(s.url + q("SELECT 1 AS a WHERE false", "json"))
    assert code == 200 and json.loads(body) == []
    code, _, body = get(s.url + q("SELECT 1 AS a WHERE false", "csv"))
    assert code == 200 and body == "a\n"
    code, _, body = get(s.url + q("DROP TABLE cycles", "csv"))
    assert code == 400 and "not DROP" in body


class _Breaking:
    """Rows whose answer breaks off after its first part (a collector gone)."""

    columns, types, left_out, exact = ["a"], ["INTEGER"], 0, True

    def chunks(self):
        yield [[1], [2]]
        raise web.QueryError("the answer broke off")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        pass


@pytest.mark.parametrize("fmt", ["csv", "json"])
def test_a_download_that_breaks_off_is_incomplete_for_the_client(two_db, serve,
                                                                 monkeypatch, fmt):
    """The status went out first, so the only way to say it: no last chunk; the client
    sees an incomplete read, never a shorter file that looks whole."""
    s = serve(db=str(two_db))
    monkeypatch.setattr(web.Source, "rows", lambda self, sql, cap, count_for=0: _Breaking())
    with pytest.raises(http.client.IncompleteRead):
        get(s.url + q("SELECT 1", fmt))


class _SlowClose(_Breaking):
    """Rows whose closing (DuckDB's, after the answer went out) takes a while."""

    closed = threading.Event()

    def chunks(self):
        yield [[1]]

    def __exit__(self, *exc):
        time.sleep(1.0)
        self.closed.set()


def test_stopping_waits_for_the_connections_being_served(two_db, monkeypatch):
    """A handler thread still closing its query when the process exits would be stopped
    inside DuckDB's C++, which aborts the process (seen: exit -6 after SIGTERM): the
    server returns only once its connections ended."""
    s = Server(web.Source(db=str(two_db)))
    slow = _SlowClose()
    monkeypatch.setattr(web.Source, "rows", lambda self, sql, cap, count_for=0: slow)
    try:
        assert get(s.url + q("SELECT 1", "csv"))[0] == 200
    finally:
        s.close()
    assert slow.closed.is_set()


def test_read_only_methods_and_host(two_db, serve):
    s = serve(db=str(two_db))
    for method in ("POST", "PUT", "DELETE", "OPTIONS", "PROPFIND"):
        code, headers, _ = get(s.url + "/", method=method)
        assert code == 405 and headers["Allow"] == "GET, HEAD", method
    code, _, body = get(s.url + "/", method="HEAD")
    assert code == 200 and body == ""
    # bound to loopback: a page of another site pointing its name at 127.0.0.1 is refused
    code, _, body = get(s.url + "/", host="evil.example:8016")
    assert code == 421 and "its own address only" in body
    port = s.url.rsplit(":", 1)[1]
    for host in (f"localhost:{port}", f"127.0.0.1:{port}", f"[::1]:{port}", "localhost"):
        assert get(s.url + "/", host=host)[0] == 200, host


def test_a_fault_or_a_crowded_query_string_is_an_answer(two_db, serve, monkeypatch):
    s = serve(db=str(two_db))
    code, _, body = get(s.url + "/query?" + "&".join(f"a{i}=1" for i in range(9)))
    assert code == 400 and "more than 8 fields" in body

    def boom(*a, **k):
        raise RuntimeError("a bug")
    monkeypatch.setattr(web_html, "query_body", boom)
    code, _, body = get(s.url + q("SELECT 1"))
    assert code == 500 and "internal error" in body


def test_host_check_parsing():
    assert httpd.is_loopback_host("localhost") and httpd.is_loopback_host("127.0.0.9")
    assert httpd.is_loopback_host("[::1]") and not httpd.is_loopback_host("10.0.0.1")
    assert not httpd.is_loopback_host("evil.example") and not httpd.is_loopback_host("")


def test_catalog_prefers_this_release_s_views(two_db):
    rels = web.catalog(web.Source(db=str(two_db)))
    names = [r.name for r in rels]
    assert len(names) == len(set(names))
    kinds = {r.name: r.kind for r in rels}
    assert kinds["cycles"] == "table" and kinds["machine_day"] == "view"
    # tables first, then views, each by name
    assert [r.kind for r in rels] == sorted((r.kind for r in rels), key=lambda k: k != "table")
    assert web.page_sql(rels[0], 1) == f'SELECT * FROM "{rels[0].name}"'
    view = next(r for r in rels if r.kind == "view")
    assert web.page_sql(view, 3, 10) == f'SELECT * FROM "{view.name}" ORDER BY ALL OFFSET 20'
    assert web._ident('a"b') == '"a""b"'


def _drip(sock: socket.socket, stop: threading.Event) -> None:
    """A request's first line, a byte every 0.2 s (each read well inside its timeout)."""
    try:
        for b in b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"x" * 400:
            if stop.wait(0.2):
                return
            sock.send(bytes([b]))
    except OSError:
        return


def test_dripping_clients_cannot_hold_the_slots(two_db, monkeypatch):
    """Clients that drip a byte at a time fill every slot; the whole-request deadline
    closes them and an honest request is answered within a few seconds."""
    monkeypatch.setattr(web, "MAX_CONNECTIONS", 3)
    monkeypatch.setattr(web, "WRITE_MARGIN", 0.0)
    s = Server(web.Source(db=str(two_db), timeout=1.5))
    stop = threading.Event()
    socks = [socket.create_connection(("127.0.0.1", int(s.url.rsplit(":", 1)[1])))
             for _ in range(3)]
    drippers = [threading.Thread(target=_drip, args=(x, stop), daemon=True) for x in socks]
    try:
        for d in drippers:
            d.start()
        time.sleep(0.3)
        t0, code = time.monotonic(), None
        while time.monotonic() - t0 < 6 and code is None:
            try:
                code = get(s.url + "/table/machines")[0]
            except (urllib.error.URLError, ConnectionError):
                time.sleep(0.2)                    # closed unanswered: all slots taken
        took = time.monotonic() - t0
        assert code == 200 and took < 4.0, f"no honest answer within 4 s ({took:.1f})"
        for x in socks:
            x.settimeout(3)
            try:
                assert x.recv(1) == b""           # closed by the server
            except ConnectionResetError:
                pass
    finally:
        stop.set()
        for d in drippers:
            d.join(5)
        for x in socks:
            x.close()
        s.close()


# -- tenants ----------------------------------------------------------------------------

def test_a_customer_s_pages_show_only_its_rows(two_db, serve):
    s = serve(db=str(two_db), customer="acme")
    code, _, index = get(s.url + "/")
    assert code == 200 and "customer acme" in index
    assert '<a href="/table/cycles">cycles</a></td><td>table</td><td class="num">3</td>' \
        in index
    assert "quarantine" not in index               # the copy holds the tenant's tables
    for path in ("/table/cycles", "/table/machines", "/view/machine_day",
                 q("SELECT DISTINCT customer_id, machine_id FROM cycles"),
                 q("SELECT * FROM machines", "csv"), q("SELECT * FROM cycles", "json")):
        code, _, text = get(s.url + path)
        assert code == 200 and "acme" in text and "m1" in text, path
        assert "beta" not in text and "b7" not in text, path
    for sql, msg in (("DELETE FROM cycles", "not DELETE"), ("COPY cycles TO 'x.csv'",
                                                            "not COPY"),
                     ("SELECT * FROM read_csv('/etc/hosts')",
                      "file system operations are disabled")):
        code, _, text = get(s.url + q(sql))
        assert code == 400 and msg in text, sql
    st = Store(two_db)
    try:
        assert st.con.execute("SELECT count(*) FROM cycles").fetchall() == [(5,)]
    finally:
        st.close()
