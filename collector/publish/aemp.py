"""ISO 15143-3 (AEMP 2.0) fleet snapshot: the counters mixed-fleet tools read.

``fleet-collector aemp --db FILE --out DIR`` writes DIR/Fleet/1.json and 1.xml, 2.json
and 2.xml, ... with 100 equipment items per page; ``--serve HOST:PORT`` serves the same
pages read-only over HTTP (GET /Fleet/1, /Fleet/2, ...), JSON or XML by the request's
``Accept`` header, recomputed at most every ``--refresh`` seconds. Counters are
cumulative sums over every cycle the database holds, so a late cycle can only raise
them. ``--customer`` limits either to one customer's machines (through the tenant
sandbox). The HTTP server is collector/publish/aemp_http.py.

The structure follows the standard's Fleet snapshot, ISO/TS 15143-3:2016 (first edition,
2016-12-01), in ISO's namespace ``http://standards.iso.org/iso/15143/-3``: the ``Fleet``
root with the attributes ``version`` (the edition followed, written as makers' feeds
write theirs, the edition's date: 20161201; JCMA's members write 20190501 in JCMA's own
namespace) and ``snapshotTime`` (when the snapshot was taken, UTC); repeated ``Links``
(``rel``, ``href``: self, prev, next, last, absolute); one ``Equipment`` per machine:
``EquipmentHeader`` (UnitInstallDateTime, OEMName, Model, EquipmentID, SerialNumber,
PIN), then dated sections, each with its own ``datetime`` (an attribute in XML, a key in
JSON): CumulativeOperatingHours (Hour), FuelUsed (FuelUnits litre, FuelConsumed),
CumulativeLoadCount (Count), CumulativePayloadTotals (PayloadUnits kilogram, Payload).
What the collector cannot measure is left out, never approximated: Distance (the agent
knows only the loaded distance r of its loading cycles, not the distance driven) and
CumulativeIdleHours (engine running, machine still: the operating hours carry engine
time but not standstill). The time series are collector/publish/aemp_series.py.

The JSON form is the same tree: ``{"Fleet": {"version": ..., "snapshotTime": ...,
"Links": [...], "Equipment": [...]}}``, each section an object with ``datetime``.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

from shared import wire
from shared.files import check_not_link, replace_file

__all__ = ["snapshot", "take", "Snapshot", "to_xml", "check_base_url", "write_snapshot",
           "page_links", "PAGE", "NS", "VERSION", "KG_PER_TONNE", "FUEL_UNITS",
           "PAYLOAD_UNITS"]

#: equipment items per page (the standard's page size)
PAGE = 100
#: the standard's XML namespace
NS = "http://standards.iso.org/iso/15143/-3"
#: the edition followed, as the root's ``version`` names it: ISO/TS 15143-3:2016, first
#: edition, by its date (makers' feeds write their edition's date: JCMA's 20190501)
VERSION = "20161201"
FUEL_UNITS = "litre"
PAYLOAD_UNITS = "kilogram"
#: the views count loads in tonnes; the standard's payload unit is the kilogram
KG_PER_TONNE = 1000

_AT = "'%Y-%m-%dT%H:%M:%SZ'"
#: per machine with data: the counters, the instant each counts to (the last cycle's end;
#: for hours and fuel also the end of the logged time of the last operating hour), and the
#: start of its first summary (a cycle or an operating hour: the agent was at work then)
_SQL = f"""
WITH c AS (SELECT machine_id, min(started_at) AS c_first, max(ended_at) AS c_end
           FROM cycles GROUP BY 1),
     o AS (SELECT machine_id, min(hour) AS o_first,
                  max(hour + to_seconds(logged_s)) AS o_end
           FROM operating GROUP BY 1)
SELECT p.machine_id, p.operating_h, p.fuel_total_l AS fuel_l, p.loads, p.tonnes,
       strftime(timezone('UTC', c.c_end), {_AT}) AS cycles_at,
       strftime(timezone('UTC', greatest(c.c_end, o.o_end)), {_AT}) AS hours_at,
       strftime(timezone('UTC', least(c.c_first, o.o_first)), {_AT}) AS installed_at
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
    left out, never invented; OEMName falls back to ``oem``) and UnitInstallDateTime
    from the machine's first summary, the counters if any."""
    header = {}
    if r is not None and r["installed_at"]:
        header["UnitInstallDateTime"] = r["installed_at"]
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
        item["CumulativeLoadCount"] = {"datetime": at, "Count": int(r["loads"] or 0)}
        item["CumulativePayloadTotals"] = {
            "datetime": at, "PayloadUnits": PAYLOAD_UNITS,
            "Payload": _num((r["tonnes"] or 0.0) * KG_PER_TONNE, 3)}
    return item


def page_links(k: int, n: int, href: Callable[[int], str]) -> list[dict]:
    """The Links of page ``k`` of ``n`` (the standard's paging): self, prev and next
    where there is one, last; ``href(i)`` is page i's URL."""
    links = [{"rel": "self", "href": href(k)}]
    if k > 1:
        links.append({"rel": "prev", "href": href(k - 1)})
    if k < n:
        links.append({"rel": "next", "href": href(k + 1)})
    links.append({"rel": "last", "href": href(n)})
    return links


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

        links = page_links(k, n, lambda i: f"{base}/Fleet/{i}{suffix}")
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


#: the root's attributes (in JSON, keys beside the children)
_ROOT_ATTRIBUTES = ("version", "snapshotTime")


def to_xml(page: dict) -> bytes:
    """A page's XML form (a Fleet page or a time series'): the same tree as its JSON
    form, in the standard's namespace, with version, snapshotTime and each section's
    datetime as attributes."""
    ((name, body),) = page.items()
    root = ET.Element(f"{{{NS}}}{name}", {k: body[k] for k in _ROOT_ATTRIBUTES if k in body})
    for key, value in body.items():
        if key not in _ROOT_ATTRIBUTES:
            _element(root, key, value)
    ET.register_namespace("", NS)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def _write(path: Path, data: bytes) -> None:
    """Replace ``path`` whole (a web server serving the folder never sends half a page),
    never through a link planted at it or at its temporary file (shared/files.py)."""
    replace_file(path, data, fsync=False)


def write_snapshot(query, out: str | Path, base_url: str | None = None,
                   oem: str | None = None) -> list[Path]:
    """Write OUT/Fleet/N.json and N.xml for every page; each page links to the pages of
    its own format under ``base_url`` (default: OUT as a file:// URL). Pages left from an
    earlier, longer snapshot are removed. The paths written, JSON then XML per page."""
    d = Path(out) / "Fleet"
    base = check_base_url(base_url or Path(out).resolve().as_uri())
    snap = take(query, oem)
    check_not_link(d)                        # OUT is the user's; Fleet/ below it ours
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
