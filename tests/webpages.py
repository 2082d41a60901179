"""What the tests of ``fleet-collector web`` share: a database of two customers, the
server in this process on a free loopback port, a GET that says its status."""

from __future__ import annotations

import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

from collector.publish import web, web_html
from collector.store.db import Store
from shared import wire
from tests.fleet import wait_until
from tests.test_rules import cycle


def two_customers(path: Path) -> Path:
    """Customers acme (machine m1, three cycles) and beta (machine b7, two cycles)."""
    st = Store(path)
    try:
        st.upsert_machine(wire.Hello(wire.SCHEMA_VERSION, "acme", "m1", "L120H", 6.0, "t"),
                          0.0)
        st.upsert_machine(wire.Hello(wire.SCHEMA_VERSION, "beta", "b7", "L90H", 4.5, "t"),
                          0.0)
        st.insert_cycles([("acme", "m1", cycle(i)) for i in range(3)]
                         + [("beta", "b7", cycle(i)) for i in range(2)], time.time())
    finally:
        st.close()
    return path


class Server:
    """serve_web in this process on a free loopback port."""

    def __init__(self, src: web.Source) -> None:
        self.stop, urls = threading.Event(), []
        self.errors: list[BaseException] = []

        def main() -> None:
            try:
                web.serve_web(src, "127.0.0.1", 0, self.stop, urls.append)
            except BaseException as e:  # noqa: BLE001  (said by the test)
                self.errors.append(e)
        self.t = threading.Thread(target=main, daemon=True)
        self.t.start()
        wait_until(lambda: urls or self.errors, 20, "the web server")
        if self.errors:
            raise self.errors[0]
        self.url = urls[0].rstrip("/")

    def close(self) -> None:
        self.stop.set()
        self.t.join(10)
        assert not self.t.is_alive()



def serving():
    """A fixture's body: start(**Source fields) -> Server, each closed at the end."""
    started: list[Server] = []

    def start(**kw) -> Server:
        s = Server(web.Source(**kw))
        started.append(s)
        return s
    yield start
    for s in started:
        s.close()


def get(url: str, method: str = "GET", host: str | None = None) -> tuple[int, dict, str]:
    req = urllib.request.Request(url, method=method)
    if host is not None:
        req.add_header("Host", host)
    try:
        with urllib.request.urlopen(req, timeout=20) as r:
            return r.status, dict(r.headers), r.read().decode()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read().decode()


def q(sql: str, fmt: str = "") -> str:
    return web_html.query_url(sql, fmt)
