"""The AEMP feed read by a client built the way public AEMP adapters are, sharing no code
with the feed (this file must not import collector.publish: checked below).

The adapters published for mixed fleets (e.g. a requests session per maker, lxml, an
xsdata model of the Fleet) do the same few things: GET with the HTTP library's default
headers (requests sends ``Accept: */*``, ``Accept-Encoding: gzip, deflate``), raise on an
HTTP error, parse the body as XML, strip every namespace (makers differ: ISO's, JCMA's),
read elements by local name, and follow the ``next`` link until the page's ``self`` is
the ``last`` one. The client below does exactly that with urllib (no requests here),
once with lxml and once with ElementTree, bounded in pages and time.

The server is a real ``fleet-collector aemp --serve`` process on a free loopback port,
stopped by the test; the figures it serves are checked against the database by plain
SQL, not by the feed's code.
"""

from __future__ import annotations

import ast
import datetime as dt
import gzip
import subprocess
import sys
import urllib.error
import urllib.request
import xml.etree.ElementTree as ET
from pathlib import Path

import duckdb
import pytest
from lxml import etree

from collector.store.db import Store
from shared import wire
from tests.fleet import free_port, wait_until

#: what requests.Session() sends when the caller sets nothing
REQUESTS_DEFAULT_HEADERS = {"User-Agent": "python-requests/2.32.3",
                            "Accept-Encoding": "gzip, deflate", "Accept": "*/*",
                            "Connection": "keep-alive"}
#: pages a client follows at most (a feed that never reaches self == last fails the test)
MAX_PAGES = 50
JCMA_NS = "http://www.jcmanet.or.jp/english2017/ISO/15143/-3/20190501"
T0 = 1765000000.0                    # 2025-12-06T05:46:40Z
#: machines in the fleet (three pages of the standard's 100) and loading cycles of m000
MACHINES, BUSY = 230, 250


def fetch(url: str) -> bytes:
    """GET with requests' default headers; HTTPError on a status >= 400 (raise_for_status),
    the body decoded as requests decodes it (gzip)."""
    req = urllib.request.Request(url, headers=REQUESTS_DEFAULT_HEADERS)
    with urllib.request.urlopen(req, timeout=10) as r:
        data = r.read()
        if r.headers.get("Content-Encoding") == "gzip":
            data = gzip.decompress(data)
        return data


def strip_lxml(data: bytes):
    """lxml, as the adapters do it: every tag to its local name, namespaces cleaned up."""
    root = etree.fromstring(data)
    for el in root.iter():
        el.tag = etree.QName(el).localname
    etree.cleanup_namespaces(root)
    return root


def strip_et(data: bytes):
    """ElementTree: the ``{namespace}`` prefix cut from every tag."""
    root = ET.fromstring(data)
    for el in root.iter():
        el.tag = el.tag.rsplit("}", 1)[-1]
    return root


def record(el) -> dict:
    """An element as the adapters' models hold it: attributes, then children by name
    (text for leaves, records for the rest)."""
    out: dict = dict(el.attrib)
    for kid in el:
        out[kid.tag] = record(kid) if len(kid) else (kid.text or "")
    return out


def links(root) -> dict[str, str]:
    return {ln.findtext("rel"): ln.findtext("href") for ln in root.findall("Links")}


def crawl(url: str, parse, item: str) -> tuple[list, list[dict]]:
    """Follow ``next`` from ``url`` until self == last (the adapters' loop, bounded): the
    roots seen and every ``item`` element's record."""
    this_page = next_page = url
    last_page = None
    roots, items = [], []
    for _ in range(MAX_PAGES):
        if this_page == last_page:
            return roots, items
        this_page = next_page
        root = parse(fetch(this_page))
        roots.append(root)
        items.extend(record(el) for el in root.findall(item))
        ln = links(root)
        assert ln.get("self") == this_page, (ln, this_page)
        next_page = ln.get("next", this_page)
        last_page = ln.get("last", this_page)
    raise AssertionError(f"no self == last within {MAX_PAGES} pages from {url}")


def utc(text: str) -> dt.datetime:
    t = dt.datetime.fromisoformat(text)
    assert t.utcoffset() == dt.timedelta(0), text
    return t


@pytest.fixture(scope="module")
def feed(tmp_path_factory):
    """A fleet of MACHINES machines (m000 with BUSY loading cycles), served by a real
    ``aemp --serve`` process: (base URL, database)."""
    db = tmp_path_factory.mktemp("aemp-client") / "f.duckdb"
    st = Store(db)
    rows = [("c", "m000", wire.CycleSummary(i, "short_loading", T0 + 40 * i, T0 + 40 * i + 30,
                                            "flbfub", 2.0, 5.0 + i % 3, 0.1))
            for i in range(BUSY)]
    rows += [("c", f"m{i:03d}", wire.CycleSummary(0, "short_loading", T0 + i, T0 + i + 30,
                                                  "flbfub", 2.0, 4.5, 0.1))
             for i in range(1, MACHINES)]
    st.insert_cycles(rows, T0)
    st.upsert_operating([("c", "m000", wire.OperatingHour("s", int(T0 // 3600 * 3600) + 3600 * h,
                                                          3000.0, 2800.0, 9.5))
                         for h in range(3)], T0)
    st.close()
    port = free_port()
    p = subprocess.Popen([sys.executable, "-m", "collector.cli", "aemp", "--db", str(db),
                          "--serve", f"127.0.0.1:{port}", "--refresh", "0"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"

    def up() -> bool:
        try:
            return bool(fetch(f"{base}/Fleet/1"))
        except OSError:
            return p.poll() is not None
    try:
        wait_until(up, 30, "the AEMP server")
        assert p.poll() is None, "the AEMP server exited"
        yield base, db
    finally:
        p.terminate()
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def sql(db: Path, q: str):
    with duckdb.connect(str(db), read_only=True) as con:
        return con.execute(q).fetchall()


@pytest.mark.parametrize("parse", [strip_lxml, strip_et], ids=["lxml", "ElementTree"])
def test_a_default_client_reads_every_page(feed, parse):
    """Default headers get XML that parses; the pages followed from /Fleet/1 hold every
    machine once; the root names the edition; the counters equal the database's."""
    base, db = feed
    roots, items = crawl(f"{base}/Fleet/1", parse, "Equipment")
    assert len(roots) == 3
    assert {r.tag for r in roots} == {"Fleet"}
    assert {r.get("version") for r in roots} == {"20161201"}          # ISO/TS 15143-3:2016
    for r in roots:
        utc(r.get("snapshotTime").replace("Z", "+00:00"))
    ids = [i["EquipmentHeader"]["EquipmentID"] for i in items]
    assert sorted(ids) == [f"m{i:03d}" for i in range(MACHINES)] and len(set(ids)) == MACHINES
    loads = sum(int(i["CumulativeLoadCount"]["Count"]) for i in items)
    kg = sum(float(i["CumulativePayloadTotals"]["Payload"]) for i in items)
    assert {i["CumulativePayloadTotals"]["PayloadUnits"] for i in items} == {"kilogram"}
    ((n, t),) = sql(db, "SELECT count(*), sum(load) FROM cycles WHERE kind LIKE '%loading'")
    assert loads == n and kg == pytest.approx(t * 1000)
    # installed: the start of the first summary, a cycle or an operating hour
    first = {r[0]: r[1] for r in sql(db, "SELECT machine_id, min(t) FROM (SELECT machine_id, "
                                          "started_at AS t FROM cycles UNION ALL SELECT "
                                          "machine_id, hour FROM operating) GROUP BY 1")}
    assert first["m000"] == dt.datetime(2025, 12, 6, 5, tzinfo=dt.UTC)
    for i in items:
        h = i["EquipmentHeader"]
        assert utc(h["UnitInstallDateTime"].replace("Z", "+00:00")) == first[h["EquipmentID"]]
        for section in ("CumulativeOperatingHours", "FuelUsed", "CumulativeLoadCount",
                        "CumulativePayloadTotals"):
            utc(i[section]["datetime"].replace("Z", "+00:00"))


def test_the_namespace_is_stripped_alike(feed):
    """The adapters' reading does not depend on the namespace: the page in JCMA's
    namespace reads the same as in ISO's."""
    base, _ = feed
    data = fetch(f"{base}/Fleet/3")
    iso = etree.QName(etree.fromstring(data)).namespace
    assert iso == "http://standards.iso.org/iso/15143/-3"
    jcma = data.replace(iso.encode(), JCMA_NS.encode())
    assert record(strip_lxml(jcma)) == record(strip_lxml(data)) == record(strip_et(data))


def test_json_only_when_asked(feed):
    """The same client asking for JSON gets JSON; with requests' defaults it never does."""
    base, _ = feed
    import json
    req = urllib.request.Request(f"{base}/Fleet/1",
                                 headers={**REQUESTS_DEFAULT_HEADERS,
                                          "Accept": "application/json"})
    with urllib.request.urlopen(req, timeout=10) as r:
        assert r.headers["Content-Type"] == "application/json"
        assert json.loads(r.read())["Fleet"]["version"] == "20161201"
    assert fetch(f"{base}/Fleet/1").lstrip().startswith(b"<?xml")
    assert json.loads(fetch(f"{base}/Fleet/1?format=json"))["Fleet"]["Links"]


def test_the_client_shares_no_code_with_the_feed():
    """This file imports nothing of collector.publish (the feed's code)."""
    tree = ast.parse(Path(__file__).read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [m for m in names if m.startswith("collector.publish")], names


def test_a_missing_page_raises(feed):
    base, _ = feed
    with pytest.raises(urllib.error.HTTPError) as e:
        fetch(f"{base}/Fleet/4")
    assert e.value.code == 404


@pytest.mark.parametrize("parse", [strip_lxml, strip_et], ids=["lxml", "ElementTree"])
def test_a_default_client_follows_a_time_series(feed, parse):
    """The standard's time-series URL answers: the client follows next until self == last
    and gets every loading cycle of the day once, each point cumulative, the last equal
    to the snapshot's count and to the database's."""
    base, db = feed
    url = (f"{base}/Fleet/Equipment/ID/m000/CumulativeLoadCount/"
           "2025-12-06T00:00:00Z/2025-12-07T00:00:00Z/1")
    roots, points = crawl(url, parse, "CumulativeLoadCount")
    assert [r.tag for r in roots] == ["CumulativeLoadCountMessages"] * 3
    counts = [int(p["Count"]) for p in points]
    assert counts == list(range(1, BUSY + 1))
    stamps = [utc(p["datetime"].replace("Z", "+00:00")) for p in points]
    assert stamps == sorted(stamps)
    ((n,),) = sql(db, "SELECT count(*) FROM cycles WHERE machine_id = 'm000' "
                      "AND kind LIKE '%loading'")
    _, items = crawl(f"{base}/Fleet/1", parse, "Equipment")
    m000 = next(i for i in items if i["EquipmentHeader"]["EquipmentID"] == "m000")
    assert counts[-1] == n == int(m000["CumulativeLoadCount"]["Count"])
    _, hours = crawl(url.replace("CumulativeLoadCount", "CumulativeOperatingHours"), parse,
                     "CumulativeOperatingHours")
    assert [float(p["Hour"]) for p in hours] == [0.83, 1.67, 2.5]
