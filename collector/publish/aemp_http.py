"""The AEMP feed served read-only over HTTP (``fleet-collector aemp --serve HOST:PORT``):
GET or HEAD the fleet snapshot at /Fleet/1, /Fleet/2, ... and the time series at
/Fleet/Equipment/ID/{id}/{Series}/{startDateUTC}/{endDateUTC}/{pageNumber}; XML unless
JSON is asked for (``Accept: application/json`` preferred to XML, or ``?format=json``),
as published feeds answer a client that sends no Accept or ``*/*``; the snapshot taken
again at most every ``--refresh`` seconds; every other method is answered 405. The pages
and their two forms are collector/publish/aemp.py's and aemp_series.py's; the server (at
most MAX_CONNECTIONS at once, REQUEST_DEADLINE per connection) is collector/publish/
httpd.py's. There is no authentication: bind to loopback, or put it behind the office's
reverse proxy.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import re
import threading
import time
from collections.abc import Callable
from urllib.parse import parse_qs, unquote, urlsplit

from collector.publish.aemp import Snapshot, check_base_url, take, to_xml
from collector.publish.aemp_series import Window, parse_instant, series_page
from collector.publish.httpd import BoundedServer, DeadlineHandler, serve_until
from shared import wire

__all__ = ["serve_snapshot", "negotiate", "OFFERS", "FORMATS", "MAX_CONNECTIONS",
           "REQUEST_TIMEOUT", "REQUEST_DEADLINE"]

#: the log lines name the module the server was part of, as before (the log format
#: shows the logger's name)
log = logging.getLogger("collector.publish.aemp")

#: the media types served, the first the default (no Accept, */*): XML, as the standard's
#: feeds answer clients that send requests' default ``Accept: */*``
OFFERS = ("application/xml", "text/xml", "application/json")
JSON = "application/json"
#: ``?format=`` names and the type each asks for (above any Accept)
FORMATS = {"xml": "application/xml", "json": JSON}


def negotiate(accept: str | None) -> str | None:
    """The media type to answer a request's ``Accept`` header with, or None (406).
    Each offer takes the quality of the most specific range that matches it (RFC 9110);
    the highest quality wins, then the more specific match, then the order of OFFERS."""
    if accept is None or not accept.strip():
        return OFFERS[0]
    ranges = []
    for part in accept.split(","):
        media, *params = (x.strip() for x in part.split(";"))
        if not media:
            continue
        q = 1.0
        for p in params:
            k, _, v = p.partition("=")
            if k.strip().lower() == "q":
                try:
                    q = min(max(float(v), 0.0), 1.0)
                except ValueError:
                    q = 0.0
        ranges.append((media.lower(), q))
    best: tuple[tuple, str] | None = None
    for i, offer in enumerate(OFFERS):
        kind = offer.split("/")[0]
        match = None
        for media, q in ranges:
            spec = (2 if media == offer else 1 if media == f"{kind}/*"
                    else 0 if media in ("*/*", "*") else -1)
            if spec >= 0 and (match is None or spec > match[0]):
                match = (spec, q)
        if match is not None and match[1] > 0:
            key = (match[1], match[0], -i)
            if best is None or key > best[0]:
                best = (key, offer)
    return best[1] if best else None


#: connections served at once; more are closed at once (a slow client holds one thread)
MAX_CONNECTIONS = 32
#: s a connection may wait for one read or write (an idle client is cut off)
REQUEST_TIMEOUT = 10.0
#: s a connection may last in all, request and answer: the per-read timeout alone lets a
#: client that drips a byte every few seconds hold its slot for ever
REQUEST_DEADLINE = 10.0


class _Server(BoundedServer):
    def __init__(self, addr: tuple[str, int], query: Callable[[str], wire.SqlResult],
                 refresh: float, base_url: str | None, oem: str | None,
                 max_connections: int, deadline: float) -> None:
        super().__init__(addr, _Handler, max_connections, deadline, log)
        self.query, self.refresh, self.base_url, self.oem = query, refresh, base_url, oem
        self._lock = threading.Lock()
        #: one query at a time on the query function (a file or the running collector)
        self.query_lock = self._lock
        self._snap: Snapshot | None = None
        self._at = 0.0

    def snapshot(self) -> Snapshot:
        """The snapshot, taken again when older than ``refresh`` seconds."""
        with self._lock:
            if self._snap is None or time.monotonic() - self._at >= self.refresh:
                self._snap = take(self.query, self.oem)
                self._at = time.monotonic()
            return self._snap


class _Handler(DeadlineHandler):
    server: _Server
    server_version = "fleet-collector-aemp/1"
    timeout = REQUEST_TIMEOUT

    def do_GET(self) -> None:  # noqa: N802  (http.server's names)
        self._reply(body=True)

    def do_HEAD(self) -> None:  # noqa: N802
        self._reply(body=False)

    def refuse_method(self) -> None:
        """405, its error as JSON like the feed's other errors."""
        self._send(405, {"error": "read-only: GET or HEAD"}, True, {"Allow": "GET, HEAD"})

    def _base(self) -> str:
        """The links' base: --base-url, else the address the server listens on. Never
        the request's Host: a client's header must not decide where the pages (which a
        proxy may cache, Cache-Control) send the next reader."""
        return self.server.base_url or f"http://{self.server.own_host()}"

    def _ctype(self, query: str) -> str | None:
        """The type to answer with: ``?format=`` if given, else by ``Accept``; None: 406."""
        fmt = parse_qs(query).get("format")
        if fmt:
            return FORMATS.get(fmt[-1].lower())
        return negotiate(self.headers.get("Accept"))

    def _reply(self, body: bool) -> None:
        url = urlsplit(self.path)
        path = url.path.rstrip("/")
        fleet = re.fullmatch(r"/Fleet(?:/(\d{1,9}))?", path)
        series = re.fullmatch(r"/Fleet/Equipment/ID/([^/]+)/([^/]+)/([^/]+)/([^/]+)"
                              r"(?:/(\d{1,9}))?", path)
        if not fleet and not series:
            return self._send(404, {"error": "not found; the snapshot is at /Fleet/1, the "
                                             "time series at /Fleet/Equipment/ID/{id}/"
                                             "{Series}/{startDateUTC}/{endDateUTC}/{page}"},
                              body)
        ctype = self._ctype(url.query)
        if ctype is None:
            return self._send(406, {"error": "not acceptable: the feed is served as "
                                             + ", ".join(OFFERS) + " (?format=xml or json)"},
                              body)
        try:
            snap = self.server.snapshot()
        except (ValueError, OSError) as e:
            log.warning("snapshot failed: %s", e)
            return self._send(503, {"error": f"snapshot unavailable: {e}"}, body)
        if fleet:
            k = int(fleet.group(1) or 1)
            if not 1 <= k <= snap.n_pages:
                return self._send(404, {"error": f"no page {k}; pages 1 to {snap.n_pages}"},
                                  body)
            page = snap.page(k, self._base())
        else:
            assert series is not None                # (one of the two matched)
            machine, name, start, end, k_text = (unquote(g) if g else g
                                                 for g in series.groups())
            try:
                w = Window(machine, name, parse_instant(start, "startDateUTC"),
                           parse_instant(end, "endDateUTC"))
            except LookupError as e:
                return self._send(404, {"error": str(e)}, body)
            except ValueError as e:
                return self._send(400, {"error": str(e)}, body)
            if not any(i["EquipmentHeader"]["EquipmentID"] == machine for i in snap.equipment):
                return self._send(404, {"error": f"no equipment {machine!r}"}, body)
            try:
                with self.server.query_lock:
                    page = series_page(self.server.query, w, int(k_text or 1), self._base(),
                                       snap.taken)
            except IndexError as e:
                return self._send(404, {"error": str(e)}, body)
            except OSError as e:
                log.warning("time series failed: %s", e)
                return self._send(503, {"error": f"time series unavailable: {e}"}, body)
        data = json.dumps(page).encode() if ctype == JSON else to_xml(page)
        self._send(200, page, body, {"Cache-Control": f"max-age={int(self.server.refresh)}",
                                     "Vary": "Accept"},
                   data=data, ctype=ctype if ctype == JSON else f"{ctype}; charset=utf-8")

    def _send(self, code: int, obj: dict, body: bool, headers: dict | None = None,
              data: bytes | None = None, ctype: str = "application/json") -> None:
        """Answer ``code`` with ``data`` (default: ``obj`` as JSON) of type ``ctype``."""
        if data is None:
            data = json.dumps(obj).encode()
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(data)))
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if body:
            self.wfile.write(data)

    def log_message(self, fmt: str, *args) -> None:
        log.info("%s %s", self.address_string(), fmt % args)


def serve_snapshot(query: Callable[[str], wire.SqlResult], host: str, port: int,
                   stop: threading.Event, refresh: float = 10.0,
                   ready: Callable[[str], None] | None = None,
                   base_url: str | None = None, oem: str | None = None) -> None:
    """Serve the snapshot read-only over HTTP until ``stop`` is set; links under
    ``base_url`` (behind a reverse proxy) or the address served on (``host``, which
    must then be one a client can reach, not 0.0.0.0 or ::). There is no
    authentication: bind to loopback, or put it behind the office's reverse proxy."""
    try:
        ip: ipaddress.IPv4Address | ipaddress.IPv6Address | None = ipaddress.ip_address(host)
    except ValueError:
        ip = None                                # a host name
    if ip is not None and ip.is_unspecified and not base_url:
        raise ValueError(f"serving on {host} (every address) needs --base-url: the "
                         "pages' links need an address clients can reach")
    public = not ip.is_loopback if ip is not None else host != "localhost"
    if public:
        log.warning("serving the fleet snapshot without authentication on %s: anyone who "
                    "can reach it reads every machine's counters", host)
    srv = _Server((host, port), query, refresh,
                  check_base_url(base_url) if base_url else None, oem,
                  MAX_CONNECTIONS, REQUEST_DEADLINE)
    url = f"http://{host}:{srv.server_address[1]}/Fleet/1"
    log.info("AEMP snapshot served at %s (recomputed at most every %g s)", url, refresh)
    if ready is not None:
        ready(url)
    serve_until(srv, stop, "aemp-http")
    log.info("AEMP server stopped")
