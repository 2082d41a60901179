"""ISO 15143-3 (AEMP 2.0) fleet snapshot: the counters mixed-fleet tools read.

``fleet-collector aemp --db FILE --out DIR`` writes DIR/Fleet/1.json and 1.xml, 2.json
and 2.xml, ... with 100 equipment items per page; ``--serve HOST:PORT`` serves the same
pages read-only over HTTP (GET /Fleet/1, /Fleet/2, ...), JSON or XML by the request's
``Accept`` header, recomputed at most every ``--refresh`` seconds. Counters are
cumulative sums over every cycle the database holds, so a late cycle can only raise
them. ``--customer`` limits either to one customer's machines (through the tenant
sandbox).

The structure follows the standard's Fleet snapshot (ISO/TS 15143-3, first edition):
the ``Fleet`` root in the namespace ``http://standards.iso.org/iso/15143/-3`` with the
attributes ``version`` (the schema's version, 1) and ``snapshotTime`` (when the
snapshot was taken, UTC); repeated ``Links`` (``rel``, ``href``: self, prev, next,
last, absolute); one ``Equipment`` per machine: ``EquipmentHeader`` (OEMName, Model,
EquipmentID, SerialNumber, PIN), then dated sections, each with its own ``datetime``
(an attribute in XML, a key in JSON): CumulativeOperatingHours (Hour), FuelUsed
(FuelUnits litre, FuelConsumed), CumulativeIdleHours (Hour), CumulativeLoadCount
(Count), CumulativePayloadTotals (PayloadUnits kilogram, Payload). No official schema
file was at hand: the element names, their nesting, the units' spelling and the paging
links were taken from the standard's element list as the published vendor feeds and
client libraries spell them; tests/test_aemp.py holds that structure as an XML Schema
and a JSON Schema and validates both representations against it.

The JSON form is the same tree: ``{"Fleet": {"version": ..., "snapshotTime": ...,
"Links": [...], "Equipment": [...]}}``, each section an object with ``datetime``.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import logging
import math
import os
import re
import threading
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import urlsplit

from shared import wire

__all__ = ["snapshot", "take", "Snapshot", "to_xml", "negotiate", "check_base_url",
           "write_snapshot", "serve_snapshot", "PAGE", "NS", "VERSION", "KG_PER_TONNE"]

log = logging.getLogger(__name__)

#: equipment items per page (the standard's page size)
PAGE = 100
#: the standard's XML namespace
NS = "http://standards.iso.org/iso/15143/-3"
#: the schema version the Fleet root's ``version`` attribute names (first edition)
VERSION = "1"
FUEL_UNITS = "litre"
PAYLOAD_UNITS = "kilogram"
#: the views count loads in tonnes; the standard's payload unit is the kilogram
KG_PER_TONNE = 1000

_AT = "'%Y-%m-%dT%H:%M:%SZ'"
#: per machine with data: the counters, and the instant each counts to (the last cycle's
#: end; for hours and fuel also the end of the logged time of the last operating hour)
_SQL = f"""
WITH c AS (SELECT machine_id, max(ended_at) AS c_end FROM cycles GROUP BY 1),
     o AS (SELECT machine_id, max(hour + to_seconds(logged_s)) AS o_end
           FROM operating GROUP BY 1)
SELECT p.machine_id, p.operating_h, p.dormant_h, p.fuel_total_l AS fuel_l, p.loads,
       p.tonnes,
       strftime(timezone('UTC', c.c_end), {_AT}) AS cycles_at,
       strftime(timezone('UTC', greatest(c.c_end, o.o_end)), {_AT}) AS hours_at
FROM machine_profile p LEFT JOIN c USING (machine_id) LEFT JOIN o USING (machine_id)
ORDER BY p.machine_id
"""
#: the registry, whole: a file from an older release lacks the newer columns, and the
#: header takes what it has
_REGISTRY = "SELECT * FROM machines ORDER BY machine_id"


def check_base_url(url: str) -> str:
    """``url`` without its trailing slash if it can prefix the pages' links (http,
    https or file, absolute, no query or fragment); ValueError naming it otherwise."""
    parts = urlsplit(url)
    if (parts.scheme not in ("http", "https", "file") or parts.query or parts.fragment
            or (parts.scheme != "file" and not parts.netloc)
            or any(ch.isspace() or not ch.isprintable() for ch in url)):
        raise ValueError(f"base URL {url!r}: expected an absolute http://, https:// or "
                         "file:// URL without query or fragment, e.g. "
                         "https://office.example/aemp")
    return url.rstrip("/")


def _query(query: Callable[[str], wire.SqlResult], sql: str) -> list[dict]:
    res = query(sql)
    if res.error:
        raise ValueError(res.error)
    return [dict(zip(res.columns, r, strict=True)) for r in res.rows]


def _num(x, digits: int) -> float:
    return round(float(x or 0.0), digits)


def _equipment(machine: str, reg: dict, r: dict | None, oem: str | None) -> dict:
    """One Equipment item: the header from the registry (a field it does not know is
    left out, never invented; OEMName falls back to ``oem``), the counters if any."""
    header = {}
    if reg.get("oem_name") or oem:
        header["OEMName"] = reg.get("oem_name") or oem
    if reg.get("model"):
        header["Model"] = reg["model"]
    header["EquipmentID"] = machine
    if reg.get("serial_number"):
        header["SerialNumber"] = reg["serial_number"]
    if reg.get("pin"):
        header["PIN"] = reg["pin"]
    item: dict = {"EquipmentHeader": header}
    if r is None:
        return item
    if r["hours_at"]:
        item["CumulativeOperatingHours"] = {"datetime": r["hours_at"],
                                            "Hour": _num(r["operating_h"], 2)}
        item["FuelUsed"] = {"datetime": r["hours_at"], "FuelUnits": FUEL_UNITS,
                            "FuelConsumed": _num(r["fuel_l"], 2)}
    if r["cycles_at"]:
        at = r["cycles_at"]
        item["CumulativeIdleHours"] = {"datetime": at, "Hour": _num(r["dormant_h"], 2)}
        item["CumulativeLoadCount"] = {"datetime": at, "Count": int(r["loads"] or 0)}
        item["CumulativePayloadTotals"] = {
            "datetime": at, "PayloadUnits": PAYLOAD_UNITS,
            "Payload": _num((r["tonnes"] or 0.0) * KG_PER_TONNE, 3)}
    return item


@dataclass(frozen=True)
class Snapshot:
    """The fleet at one instant: ``taken`` (ISO 8601, UTC, Z) and one item per machine;
    pages are built from it for a base URL."""

    taken: str
    equipment: tuple[dict, ...]

    @property
    def n_pages(self) -> int:
        return max(1, math.ceil(len(self.equipment) / PAGE))

    def page(self, k: int, base: str, suffix: str = "") -> dict:
        """Page ``k`` (1-based) in its JSON form, its links ``base``/Fleet/N``suffix``."""
        n = self.n_pages
        if not 1 <= k <= n:
            raise IndexError(f"no page {k}; pages 1 to {n}")

        def href(i: int) -> str:
            return f"{base}/Fleet/{i}{suffix}"
        links = [{"rel": "self", "href": href(k)}]
        if k > 1:
            links.append({"rel": "prev", "href": href(k - 1)})
        if k < n:
            links.append({"rel": "next", "href": href(k + 1)})
        links.append({"rel": "last", "href": href(n)})
        return {"Fleet": {"version": VERSION, "snapshotTime": self.taken, "Links": links,
                          "Equipment": list(self.equipment[(k - 1) * PAGE:k * PAGE])}}


def take(query: Callable[[str], wire.SqlResult], oem: str | None = None,
         now: dt.datetime | None = None) -> Snapshot:
    """The snapshot now (or at ``now``): every registered machine and every machine
    with data, by machine id; ValueError when a query fails."""
    taken = (now or dt.datetime.now(dt.UTC)).astimezone(dt.UTC)
    counters = {r["machine_id"]: r for r in _query(query, _SQL)}
    registry = {r["machine_id"]: r for r in _query(query, _REGISTRY)}
    items = tuple(_equipment(m, registry.get(m, {}), counters.get(m), oem)
                  for m in sorted(counters.keys() | registry.keys()))
    return Snapshot(taken.strftime("%Y-%m-%dT%H:%M:%SZ"), items)


def snapshot(query: Callable[[str], wire.SqlResult], base_url: str, suffix: str = "",
             oem: str | None = None, now: dt.datetime | None = None) -> list[dict]:
    """Every page of the snapshot now, in the JSON form, linked under ``base_url``."""
    snap = take(query, oem, now)
    base = check_base_url(base_url)
    return [snap.page(k, base, suffix) for k in range(1, snap.n_pages + 1)]


def _text(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        t = repr(v)
        return format(v, "f") if "e" in t else t   # xs:decimal has no exponent
    return str(v)


def _element(parent: ET.Element, name: str, value) -> None:
    if isinstance(value, list):
        for item in value:
            _element(parent, name, item)
        return
    el = ET.SubElement(parent, f"{{{NS}}}{name}")
    if isinstance(value, dict):
        for k, v in value.items():
            if k == "datetime":               # every dated section: an attribute
                el.set(k, v)
            else:
                _element(el, k, v)
    else:
        el.text = _text(value)


def to_xml(page: dict) -> bytes:
    """A page's XML form: the same tree as its JSON form, in the standard's namespace,
    with version, snapshotTime and each section's datetime as attributes."""
    fleet = page["Fleet"]
    root = ET.Element(f"{{{NS}}}Fleet", {"version": fleet["version"],
                                          "snapshotTime": fleet["snapshotTime"]})
    for key in ("Links", "Equipment"):
        _element(root, key, fleet[key])
    ET.register_namespace("", NS)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def _write(path: Path, data: bytes) -> None:
    """Replace ``path`` whole (a web server serving the folder never sends half a page)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_snapshot(query, out: str | Path, base_url: str | None = None,
                   oem: str | None = None) -> list[Path]:
    """Write OUT/Fleet/N.json and N.xml for every page; each page links to the pages of
    its own format under ``base_url`` (default: OUT as a file:// URL). Pages left from an
    earlier, longer snapshot are removed. The paths written, JSON then XML per page."""
    d = Path(out) / "Fleet"
    base = check_base_url(base_url or Path(out).resolve().as_uri())
    snap = take(query, oem)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(1, snap.n_pages + 1):
        for suffix in (".json", ".xml"):
            page = snap.page(k, base, suffix)
            data = (json.dumps(page, indent=1).encode() if suffix == ".json"
                    else to_xml(page))
            p = d / f"{k}{suffix}"
            _write(p, data)
            paths.append(p)
    for old in d.iterdir():
        m = re.fullmatch(r"(\d+)\.(json|xml)", old.name)
        if m and int(m.group(1)) > snap.n_pages:
            old.unlink()
    return paths


#: the media types served, the first the default (no Accept, */*)
OFFERS = ("application/json", "application/xml", "text/xml")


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


#: a Host header that may go into a link: a name or address, an optional port
_HOST = re.compile(r"(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+)(?::\d{1,5})?")


#: connections served at once; more are closed at once (a slow client holds one thread)
MAX_CONNECTIONS = 32
#: s a connection may take to send its request (slow clients are cut off)
REQUEST_TIMEOUT = 10.0


class _Server(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, addr, query, refresh: float, base_url: str | None = None,
                 oem: str | None = None) -> None:
        super().__init__(addr, _Handler)
        self.query, self.refresh, self.base_url, self.oem = query, refresh, base_url, oem
        self._slots = threading.BoundedSemaphore(MAX_CONNECTIONS)
        self._lock = threading.Lock()
        self._snap: Snapshot | None = None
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

    def snapshot(self) -> Snapshot:
        """The snapshot, taken again when older than ``refresh`` seconds."""
        with self._lock:
            if self._snap is None or time.monotonic() - self._at >= self.refresh:
                self._snap = take(self.query, self.oem)
                self._at = time.monotonic()
            return self._snap

    def own_host(self) -> str:
        addr, port = self.server_address[:2]
        host = addr.decode() if isinstance(addr, bytes) else addr    # (a str on IP sockets)
        return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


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

    def _base(self) -> str:
        """The links' base: --base-url, else this request's Host (when it is a plain
        host[:port]), else the address the server listens on."""
        if self.server.base_url:
            return self.server.base_url
        host = (self.headers.get("Host") or "").strip()
        if len(host) > 255 or not _HOST.fullmatch(host):
            host = self.server.own_host()
        return f"http://{host}"

    def _reply(self, body: bool) -> None:
        m = re.fullmatch(r"/Fleet(?:/(\d{1,9}))?", urlsplit(self.path).path.rstrip("/"))
        if not m:
            return self._send(404, {"error": "not found; the snapshot is at /Fleet/1"}, body)
        ctype = negotiate(self.headers.get("Accept"))
        if ctype is None:
            return self._send(406, {"error": "not acceptable: the snapshot is served as "
                                             + ", ".join(OFFERS)}, body)
        try:
            snap = self.server.snapshot()
        except (ValueError, OSError) as e:
            log.warning("snapshot failed: %s", e)
            return self._send(503, {"error": f"snapshot unavailable: {e}"}, body)
        k = int(m.group(1) or 1)
        if not 1 <= k <= snap.n_pages:
            return self._send(404, {"error": f"no page {k}; pages 1 to {snap.n_pages}"},
                              body)
        page = snap.page(k, self._base())
        data = json.dumps(page).encode() if ctype == OFFERS[0] else to_xml(page)
        self._send(200, page, body, {"Cache-Control": f"max-age={int(self.server.refresh)}",
                                     "Vary": "Accept"},
                   data=data, ctype=ctype if ctype == OFFERS[0] else f"{ctype}; charset=utf-8")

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
    ``base_url`` (behind a reverse proxy) or the request's Host. There is no
    authentication: bind to loopback, or put it behind the office's reverse proxy."""
    try:
        public = not ipaddress.ip_address(host).is_loopback
    except ValueError:
        public = host != "localhost"
    if public:
        log.warning("serving the fleet snapshot without authentication on %s: anyone who "
                    "can reach it reads every machine's counters", host)
    srv = _Server((host, port), query, refresh,
                  check_base_url(base_url) if base_url else None, oem)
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
