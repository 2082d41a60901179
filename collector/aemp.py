"""ISO 15143-3 (AEMP 2.0) fleet snapshot: the counters mixed-fleet tools read.

``fleet-collector aemp --db FILE --out DIR`` writes DIR/Fleet/1.json, 2.json, ... with
100 equipment items per page and self/next links; ``--serve HOST:PORT`` serves the
same pages read-only over HTTP (GET /Fleet/1, /Fleet/2, ...), recomputed at most every
``--refresh`` seconds. Counters are cumulative sums over every cycle the database
holds, so a late cycle can only raise them. ``--customer`` limits either to one
customer's machines (through the tenant sandbox).
"""

from __future__ import annotations

import ipaddress
import json
import logging
import re
import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import urlsplit

from shared import wire

__all__ = ["snapshot", "write_snapshot", "serve_snapshot", "PAGE"]

log = logging.getLogger(__name__)

PAGE = 100
OEM = "Wheel-loader usage (simulated fleet)"

_SQL = """
SELECT p.machine_id, p.customer_id, coalesce(m.model, p.model) AS model,
       p.operating_h, p.dormant_h, p.fuel_total_l AS fuel_l, p.loads, p.tonnes,
       strftime(timezone('UTC', t.last_end), '%Y-%m-%dT%H:%M:%SZ') AS at
FROM machine_profile p
JOIN (SELECT machine_id, max(ended_at) AS last_end FROM cycles GROUP BY 1) t USING (machine_id)
LEFT JOIN machines m USING (machine_id)
ORDER BY p.machine_id
"""


def snapshot(query: Callable[[str], wire.SqlResult], base_url: str = "Fleet"
             ) -> list[dict]:
    res = query(_SQL)
    if res.error:
        raise ValueError(res.error)
    rows = [dict(zip(res.columns, r, strict=True)) for r in res.rows]
    pages = []
    n_pages = max(1, -(-len(rows) // PAGE))
    for k in range(n_pages):
        items = []
        for r in rows[k * PAGE:(k + 1) * PAGE]:
            at = r["at"]
            items.append({
                "EquipmentHeader": {"OEMName": OEM, "Model": r["model"],
                                    "EquipmentID": r["machine_id"],
                                    "SerialNumber": r["machine_id"],
                                    "CustomerID": r["customer_id"]},
                "CumulativeOperatingHours": {"datetime": at,
                                             "Hour": round(r["operating_h"] or 0.0, 2)},
                "CumulativeIdleHours": {"datetime": at,
                                        "Hour": round(r["dormant_h"] or 0.0, 2)},
                "FuelUsed": {"datetime": at, "FuelUnits": "litre",
                             "FuelConsumed": round(r["fuel_l"] or 0.0, 2)},
                "CumulativeLoadCount": {"datetime": at, "Count": int(r["loads"] or 0)},
                "CumulativePayloadTotals": {"datetime": at, "PayloadUnits": "tonne",
                                            "Payload": round(r["tonnes"] or 0.0, 2)},
            })
        links = [{"rel": "self", "href": f"{base_url}/{k + 1}"}]
        if k + 1 < n_pages:
            links.append({"rel": "next", "href": f"{base_url}/{k + 2}"})
        pages.append({"Fleet": {"version": "2", "snapshotTime": max(
            (i["CumulativeOperatingHours"]["datetime"] for i in items), default=None),
            "Links": links, "Equipment": items}})
    return pages


def write_snapshot(query, out: str | Path) -> list[Path]:
    d = Path(out) / "Fleet"
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, page in enumerate(snapshot(query), 1):
        p = d / f"{k}.json"
        p.write_text(json.dumps(page, indent=1), encoding="utf-8")
        paths.append(p)
    return paths


#: connections served at once; more are closed at once (a slow client holds one thread)
MAX_CONNECTIONS = 32
#: s a connection may take to send its request (slow clients are cut off)
REQUEST_TIMEOUT = 10.0


class _Server(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, addr, query, refresh: float) -> None:
        super().__init__(addr, _Handler)
        self.query, self.refresh = query, refresh
        self._slots = threading.BoundedSemaphore(MAX_CONNECTIONS)
        self._lock = threading.Lock()
        self._pages: list[dict] | None = None
        self._at = 0.0

    def process_request(self, request, client_address) -> None:
        if not self._slots.acquire(blocking=False):
            log.warning("%d connections open: refusing %s", MAX_CONNECTIONS, client_address[0])
            self.shutdown_request(request)
            return
        super().process_request(request, client_address)

    def process_request_thread(self, request, client_address) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()

    def pages(self) -> list[dict]:
        """The snapshot, recomputed when older than ``refresh`` seconds."""
        with self._lock:
            if self._pages is None or time.monotonic() - self._at >= self.refresh:
                self._pages = snapshot(self.query, base_url="/Fleet")
                self._at = time.monotonic()
            return self._pages


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    server_version = "fleet-collector-aemp/1"
    timeout = REQUEST_TIMEOUT

    def do_GET(self) -> None:  # noqa: N802  (http.server's names)
        self._reply(body=True)

    def do_HEAD(self) -> None:  # noqa: N802
        self._reply(body=False)

    def _refuse(self) -> None:
        self._send(405, {"error": "read-only: GET or HEAD"}, True, {"Allow": "GET, HEAD"})

    def __getattr__(self, name: str):
        # every method but GET and HEAD (OPTIONS, TRACE, PROPFIND, ...): 405, not 501
        if name.startswith("do_"):
            return self._refuse
        raise AttributeError(name)

    def _reply(self, body: bool) -> None:
        m = re.fullmatch(r"/Fleet(?:/(\d{1,9}))?", urlsplit(self.path).path.rstrip("/"))
        if not m:
            return self._send(404, {"error": "not found; the snapshot is at /Fleet/1"}, body)
        try:
            pages = self.server.pages()
        except (ValueError, OSError) as e:
            log.warning("snapshot failed: %s", e)
            return self._send(503, {"error": f"snapshot unavailable: {e}"}, body)
        k = int(m.group(1) or 1)
        if not 1 <= k <= len(pages):
            return self._send(404, {"error": f"no page {k}; pages 1 to {len(pages)}"}, body)
        self._send(200, pages[k - 1], body,
                   {"Cache-Control": f"max-age={int(self.server.refresh)}"})

    def _send(self, code: int, obj: dict, body: bool, headers: dict | None = None) -> None:
        data = json.dumps(obj).encode()
        self.send_response(code)
        self.send_header("Content-Type", "application/json")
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
                   ready: Callable[[str], None] | None = None) -> None:
    """Serve the snapshot read-only over HTTP until ``stop`` is set. There is no
    authentication: bind to loopback, or put it behind the office's reverse proxy."""
    try:
        public = not ipaddress.ip_address(host).is_loopback
    except ValueError:
        public = host != "localhost"
    if public:
        log.warning("serving the fleet snapshot without authentication on %s: anyone who "
                    "can reach it reads every machine's counters", host)
    srv = _Server((host, port), query, refresh)
    url = f"http://{host}:{srv.server_address[1]}/Fleet/1"
    t = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.2},
                         name="aemp-http", daemon=True)
    t.start()
    log.info("AEMP snapshot served at %s (recomputed at most every %g s)", url, refresh)
    if ready is not None:
        ready(url)
    try:
        stop.wait()
    finally:
        srv.shutdown()
        srv.server_close()
        t.join(timeout=5)
    log.info("AEMP server stopped")
