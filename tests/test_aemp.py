"""The AEMP (ISO 15143-3) feed: conformance of both representations to the standard's
structure, units, paging, content negotiation, the header from the machine registry.

The structure below is the standard's Fleet snapshot transcribed from its element list
(ISO/TS 15143-3, first edition; no official schema file was at hand): element names,
nesting and the units' spelling as the published vendor feeds and AEMP client libraries
use them, the Fleet root in the namespace http://standards.iso.org/iso/15143/-3 with
``version`` and ``snapshotTime``, each dated section with its own ``datetime`` (an XML
attribute; a JSON key), repeated ``Links`` of ``rel`` and ``href``. It is held twice: as
an XML Schema (validated with lxml) and as a JSON Schema (validated with jsonschema),
both strict about names (no element the standard does not have), cardinality and types;
the XML Schema also holds the time series' pages ({Series}Messages). A schema written
here can only check what its authors believed: tests/test_aemp_client.py reads the
served feed with a client built like the public AEMP adapters, sharing no code with it.
"""

from __future__ import annotations

import datetime as dt
import json
import subprocess
import sys
import threading
import urllib.error
import urllib.request

import jsonschema
import pytest
from lxml import etree

from collector.publish import aemp, aemp_http
from collector.query.run import run_sql
from collector.store.db import Store
from shared import wire

NS = "http://standards.iso.org/iso/15143/-3"
T0 = 1765000000.0                     # 2025-12-06T05:46:40Z

FLEET_XSD = b"""<?xml version="1.0" encoding="UTF-8"?>
<xs:schema xmlns:xs="http://www.w3.org/2001/XMLSchema"
           xmlns="http://standards.iso.org/iso/15143/-3"
           targetNamespace="http://standards.iso.org/iso/15143/-3"
           elementFormDefault="qualified" attributeFormDefault="unqualified">
  <xs:simpleType name="UtcDateTime">
    <xs:restriction base="xs:dateTime"><xs:pattern value=".+Z"/></xs:restriction>
  </xs:simpleType>
  <xs:simpleType name="NonNegative">
    <xs:restriction base="xs:decimal"><xs:minInclusive value="0"/></xs:restriction>
  </xs:simpleType>
  <xs:simpleType name="Percent">
    <xs:restriction base="xs:decimal">
      <xs:minInclusive value="0"/><xs:maxInclusive value="100"/>
    </xs:restriction>
  </xs:simpleType>
  <xs:simpleType name="Text">
    <xs:restriction base="xs:string"><xs:minLength value="1"/></xs:restriction>
  </xs:simpleType>
  <xs:simpleType name="Rel">
    <xs:restriction base="xs:string">
      <xs:enumeration value="self"/><xs:enumeration value="prev"/>
      <xs:enumeration value="next"/><xs:enumeration value="last"/>
    </xs:restriction>
  </xs:simpleType>
  <xs:simpleType name="FuelUnits">
    <xs:restriction base="xs:string"><xs:enumeration value="litre"/></xs:restriction>
  </xs:simpleType>
  <xs:simpleType name="PayloadUnits">
    <xs:restriction base="xs:string"><xs:enumeration value="kilogram"/></xs:restriction>
  </xs:simpleType>
  <xs:simpleType name="LengthUnits">
    <xs:restriction base="xs:string">
      <xs:enumeration value="metre"/><xs:enumeration value="kilometre"/>
    </xs:restriction>
  </xs:simpleType>

  <xs:complexType name="Links">
    <xs:sequence>
      <xs:element name="rel" type="Rel"/>
      <xs:element name="href" type="xs:anyURI"/>
    </xs:sequence>
  </xs:complexType>
  <xs:complexType name="EquipmentHeader">
    <xs:sequence>
      <xs:element name="UnitInstallDateTime" type="UtcDateTime" minOccurs="0"/>
      <xs:element name="OEMName" type="Text" minOccurs="0"/>
      <xs:element name="Model" type="Text" minOccurs="0"/>
      <xs:element name="EquipmentID" type="Text" minOccurs="0"/>
      <xs:element name="SerialNumber" type="Text" minOccurs="0"/>
      <xs:element name="PIN" type="Text" minOccurs="0"/>
    </xs:sequence>
  </xs:complexType>
  <xs:complexType name="Location">
    <xs:sequence>
      <xs:element name="Latitude" type="xs:decimal"/>
      <xs:element name="Longitude" type="xs:decimal"/>
      <xs:element name="Altitude" type="xs:decimal" minOccurs="0"/>
      <xs:element name="AltitudeUnits" type="LengthUnits" minOccurs="0"/>
    </xs:sequence>
    <xs:attribute name="datetime" type="UtcDateTime" use="required"/>
  </xs:complexType>
  <xs:complexType name="Hours">
    <xs:sequence><xs:element name="Hour" type="NonNegative"/></xs:sequence>
    <xs:attribute name="datetime" type="UtcDateTime" use="required"/>
  </xs:complexType>
  <xs:complexType name="Fuel">
    <xs:sequence>
      <xs:element name="FuelUnits" type="FuelUnits"/>
      <xs:element name="FuelConsumed" type="NonNegative"/>
    </xs:sequence>
    <xs:attribute name="datetime" type="UtcDateTime" use="required"/>
  </xs:complexType>
  <xs:complexType name="Distance">
    <xs:sequence>
      <xs:element name="OdometerUnits" type="LengthUnits"/>
      <xs:element name="Odometer" type="NonNegative"/>
    </xs:sequence>
    <xs:attribute name="datetime" type="UtcDateTime" use="required"/>
  </xs:complexType>
  <xs:complexType name="Remaining">
    <xs:sequence><xs:element name="Percent" type="Percent"/></xs:sequence>
    <xs:attribute name="datetime" type="UtcDateTime" use="required"/>
  </xs:complexType>
  <xs:complexType name="EngineStatus">
    <xs:sequence>
      <xs:element name="EngineNumber" type="xs:string" minOccurs="0"/>
      <xs:element name="Running" type="xs:boolean"/>
    </xs:sequence>
    <xs:attribute name="datetime" type="UtcDateTime" use="required"/>
  </xs:complexType>
  <xs:complexType name="LoadCount">
    <xs:sequence><xs:element name="Count" type="xs:nonNegativeInteger"/></xs:sequence>
    <xs:attribute name="datetime" type="UtcDateTime" use="required"/>
  </xs:complexType>
  <xs:complexType name="PayloadTotals">
    <xs:sequence>
      <xs:element name="PayloadUnits" type="PayloadUnits"/>
      <xs:element name="Payload" type="NonNegative"/>
    </xs:sequence>
    <xs:attribute name="datetime" type="UtcDateTime" use="required"/>
  </xs:complexType>
  <xs:complexType name="Equipment">
    <xs:all>
      <xs:element name="EquipmentHeader" type="EquipmentHeader"/>
      <xs:element name="Location" type="Location" minOccurs="0"/>
      <xs:element name="CumulativeOperatingHours" type="Hours" minOccurs="0"/>
      <xs:element name="FuelUsed" type="Fuel" minOccurs="0"/>
      <xs:element name="FuelUsedLast24" type="Fuel" minOccurs="0"/>
      <xs:element name="Distance" type="Distance" minOccurs="0"/>
      <xs:element name="CumulativeIdleHours" type="Hours" minOccurs="0"/>
      <xs:element name="FuelRemaining" type="Remaining" minOccurs="0"/>
      <xs:element name="DEFRemaining" type="Remaining" minOccurs="0"/>
      <xs:element name="EngineStatus" type="EngineStatus" minOccurs="0"/>
      <xs:element name="CumulativePowerTakeOffHours" type="Hours" minOccurs="0"/>
      <xs:element name="CumulativeLoadCount" type="LoadCount" minOccurs="0"/>
      <xs:element name="CumulativePayloadTotals" type="PayloadTotals" minOccurs="0"/>
      <xs:element name="CumulativeActiveRegenerationHours" type="Hours" minOccurs="0"/>
      <xs:element name="CumulativeIdleNonOperatingHours" type="Hours" minOccurs="0"/>
    </xs:all>
  </xs:complexType>
  <xs:element name="Fleet">
    <xs:complexType>
      <xs:sequence>
        <xs:element name="Links" type="Links" maxOccurs="unbounded"/>
        <xs:element name="Equipment" type="Equipment" minOccurs="0" maxOccurs="unbounded"/>
      </xs:sequence>
      <xs:attribute name="version" type="xs:positiveInteger" use="required"/>
      <xs:attribute name="snapshotTime" type="UtcDateTime" use="required"/>
    </xs:complexType>
  </xs:element>
  <xs:element name="CumulativeOperatingHoursMessages">
    <xs:complexType>
      <xs:sequence>
        <xs:element name="Links" type="Links" maxOccurs="unbounded"/>
        <xs:element name="CumulativeOperatingHours" type="Hours" minOccurs="0" maxOccurs="100"/>
      </xs:sequence>
      <xs:attribute name="version" type="xs:positiveInteger" use="required"/>
      <xs:attribute name="snapshotTime" type="UtcDateTime" use="required"/>
    </xs:complexType>
  </xs:element>
  <xs:element name="FuelUsedMessages">
    <xs:complexType>
      <xs:sequence>
        <xs:element name="Links" type="Links" maxOccurs="unbounded"/>
        <xs:element name="FuelUsed" type="Fuel" minOccurs="0" maxOccurs="100"/>
      </xs:sequence>
      <xs:attribute name="version" type="xs:positiveInteger" use="required"/>
      <xs:attribute name="snapshotTime" type="UtcDateTime" use="required"/>
    </xs:complexType>
  </xs:element>
  <xs:element name="CumulativeLoadCountMessages">
    <xs:complexType>
      <xs:sequence>
        <xs:element name="Links" type="Links" maxOccurs="unbounded"/>
        <xs:element name="CumulativeLoadCount" type="LoadCount" minOccurs="0" maxOccurs="100"/>
      </xs:sequence>
      <xs:attribute name="version" type="xs:positiveInteger" use="required"/>
      <xs:attribute name="snapshotTime" type="UtcDateTime" use="required"/>
    </xs:complexType>
  </xs:element>
  <xs:element name="CumulativePayloadTotalsMessages">
    <xs:complexType>
      <xs:sequence>
        <xs:element name="Links" type="Links" maxOccurs="unbounded"/>
        <xs:element name="CumulativePayloadTotals" type="PayloadTotals"
                    minOccurs="0" maxOccurs="100"/>
      </xs:sequence>
      <xs:attribute name="version" type="xs:positiveInteger" use="required"/>
      <xs:attribute name="snapshotTime" type="UtcDateTime" use="required"/>
    </xs:complexType>
  </xs:element>
</xs:schema>
"""

_DT = {"type": "string", "pattern": r"^\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}(\.\d+)?Z$"}
_NN = {"type": "number", "minimum": 0}
_TEXT = {"type": "string", "minLength": 1}


def _section(**fields) -> dict:
    return {"type": "object", "additionalProperties": False,
            "required": ["datetime", *(k for k, v in fields.items() if v[1])],
            "properties": {"datetime": _DT, **{k: v[0] for k, v in fields.items()}}}


_HOURS = _section(Hour=(_NN, True))
_FUEL = _section(FuelUnits=({"enum": ["litre"]}, True), FuelConsumed=(_NN, True))
_LENGTH = {"enum": ["metre", "kilometre"]}
_PERCENT = _section(Percent=({"type": "number", "minimum": 0, "maximum": 100}, True))
FLEET_JSON_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "type": "object", "additionalProperties": False, "required": ["Fleet"],
    "properties": {"Fleet": {
        "type": "object", "additionalProperties": False,
        "required": ["version", "snapshotTime", "Links"],
        "properties": {
            "version": {"type": "string", "pattern": "^[1-9][0-9]*$"},
            "snapshotTime": _DT,
            "Links": {"type": "array", "minItems": 1, "items": {
                "type": "object", "additionalProperties": False, "required": ["rel", "href"],
                "properties": {"rel": {"enum": ["self", "prev", "next", "last"]},
                               "href": {"type": "string", "format": "uri",
                                        "pattern": "^(https?|file)://"}}}},
            "Equipment": {"type": "array", "items": {
                "type": "object", "additionalProperties": False,
                "required": ["EquipmentHeader"],
                "properties": {
                    "EquipmentHeader": {
                        "type": "object", "additionalProperties": False,
                        "properties": {"UnitInstallDateTime": _DT, "OEMName": _TEXT,
                                       "Model": _TEXT, "EquipmentID": _TEXT,
                                       "SerialNumber": _TEXT, "PIN": _TEXT}},
                    "Location": _section(Latitude=({"type": "number"}, True),
                                         Longitude=({"type": "number"}, True),
                                         Altitude=({"type": "number"}, False),
                                         AltitudeUnits=(_LENGTH, False)),
                    "CumulativeOperatingHours": _HOURS,
                    "FuelUsed": _FUEL,
                    "FuelUsedLast24": _FUEL,
                    "Distance": _section(OdometerUnits=(_LENGTH, True), Odometer=(_NN, True)),
                    "CumulativeIdleHours": _HOURS,
                    "FuelRemaining": _PERCENT,
                    "DEFRemaining": _PERCENT,
                    "EngineStatus": _section(EngineNumber=({"type": "string"}, False),
                                             Running=({"type": "boolean"}, True)),
                    "CumulativePowerTakeOffHours": _HOURS,
                    "CumulativeLoadCount": _section(
                        Count=({"type": "integer", "minimum": 0}, True)),
                    "CumulativePayloadTotals": _section(
                        PayloadUnits=({"enum": ["kilogram"]}, True), Payload=(_NN, True)),
                    "CumulativeActiveRegenerationHours": _HOURS,
                    "CumulativeIdleNonOperatingHours": _HOURS}}}}}}}
#: the numbers among the leaves, by element name (XML text reads back as these)
NUMBERS = {"Hour": float, "FuelConsumed": float, "Payload": float, "Count": int,
           "Latitude": float, "Longitude": float, "Altitude": float, "Odometer": float,
           "Percent": float}

_XSD = etree.XMLSchema(etree.fromstring(FLEET_XSD))
_JSON = jsonschema.Draft202012Validator(
    FLEET_JSON_SCHEMA, format_checker=jsonschema.Draft202012Validator.FORMAT_CHECKER)


def check_xml(data: bytes) -> etree._Element:
    doc = etree.fromstring(data)
    if not _XSD.validate(doc):
        raise AssertionError(f"XML page not conforming: {_XSD.error_log}")
    return doc


def check_json(page: dict) -> dict:
    errors = sorted(_JSON.iter_errors(page), key=str)
    assert not errors, f"JSON page not conforming: {errors[0].message} at " \
                       f"{'/'.join(map(str, errors[0].absolute_path))}"
    return page


def xml_as_json(doc: etree._Element) -> dict:
    """An XML page read back into the JSON form's tree (for comparing the two)."""
    def local(el):
        return etree.QName(el).localname

    def node(el):
        kids = list(el)
        if not kids:
            f = NUMBERS.get(local(el), str)
            return f(el.text) if f is not str else (el.text or "")
        out: dict = dict(el.attrib)
        for k in kids:
            out[local(k)] = node(k)
        return out
    fleet = {"version": doc.get("version"), "snapshotTime": doc.get("snapshotTime"),
             "Links": [node(el) for el in doc if local(el) == "Links"]}
    eq = [node(el) for el in doc if local(el) == "Equipment"]
    if eq:
        fleet["Equipment"] = eq
    return {"Fleet": fleet}


def _strip_suffix(page: dict, suffix: str) -> dict:
    page = json.loads(json.dumps(page))
    for link in page["Fleet"]["Links"]:
        assert link["href"].endswith(suffix), link
        link["href"] = link["href"][:-len(suffix)]
    if not page["Fleet"].get("Equipment"):
        page["Fleet"].pop("Equipment", None)
    return page


def cyc(seq, start, kind="short_loading", load=5.0, length=30.0, fuel=0.1):
    return wire.CycleSummary(seq, kind, start, start + length, "flbfub", 2.0,
                             load if kind.endswith("loading") else None, fuel)


def q(db):
    return lambda sql: run_sql(str(db), sql, 1_000_000)


def cli(*args: str, timeout: float = 60):
    return subprocess.run([sys.executable, "-m", "collector.cli", *args],
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def mixed(tmp_path):
    """A fleet of every kind of registry entry: full header (m1), model only (m2), cycles
    without a hello (m3), a hello without data (m4), operating reports only (m5)."""
    db = tmp_path / "f.duckdb"
    st = Store(db)
    for m in ("m1", "m2", "m4", "m5"):
        st.upsert_machine(wire.Hello(1, "c", m, "L120H", 6.0, "t"), T0)
    st.set_machine_field("m1", "oem_name", "Volvo")
    st.set_machine_field("m1", "serial_number", "L120H-4711")
    st.set_machine_field("m1", "pin", "VCEL120HV00004711")
    st.insert_cycles([("c", "m1", cyc(i, T0 + 40 * i)) for i in range(3)]
                     + [("c", "m1", cyc(3, T0 + 200, "dormant", length=360))]
                     + [("c", "m2", cyc(0, T0, "cleaning"))]
                     + [("c", "m3", cyc(0, T0, load=2.5))], T0)
    st.upsert_operating([("c", "m5", wire.OperatingHour("s", int(T0 // 3600 * 3600), 1800.0,
                                                       1700.0, 7.25))], T0)
    st.close()
    return db


def test_conformance_xml_and_json(mixed, tmp_path):
    """Every page written, XML and JSON, validates against the standard's structure and
    both carry the same data; the header comes from the registry, left out where it
    knows nothing (never invented), each counter has its own datetime."""
    out = tmp_path / "out"
    r = cli("aemp", "--db", str(mixed), "--out", str(out), "--base-url",
            "https://office.example/aemp/")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"wrote 1 page(s), JSON and XML, under {out / 'Fleet'}"
    assert sorted(p.name for p in (out / "Fleet").iterdir()) == ["1.json", "1.xml"]
    page = check_json(json.loads((out / "Fleet" / "1.json").read_text()))
    doc = check_xml((out / "Fleet" / "1.xml").read_bytes())
    assert etree.QName(doc).namespace == NS and doc.get("version") == "20161201"
    assert _strip_suffix(xml_as_json(doc), ".xml") == _strip_suffix(page, ".json")
    fleet = page["Fleet"]
    assert fleet["Links"] == [{"rel": "self", "href": "https://office.example/aemp/Fleet/1.json"},
                              {"rel": "last", "href": "https://office.example/aemp/Fleet/1.json"}]
    items = {i["EquipmentHeader"]["EquipmentID"]: i for i in fleet["Equipment"]}
    assert list(items) == ["m1", "m2", "m3", "m4", "m5"]
    assert items["m1"]["EquipmentHeader"] == {
        "UnitInstallDateTime": "2025-12-06T05:46:40Z",        # its first cycle's start
        "OEMName": "Volvo", "Model": "L120H", "EquipmentID": "m1",
        "SerialNumber": "L120H-4711", "PIN": "VCEL120HV00004711"}
    assert items["m2"]["EquipmentHeader"] == {"UnitInstallDateTime": "2025-12-06T05:46:40Z",
                                              "Model": "L120H", "EquipmentID": "m2"}
    assert items["m3"]["EquipmentHeader"] == {"UnitInstallDateTime": "2025-12-06T05:46:40Z",
                                              "EquipmentID": "m3"}
    # operating reports only: installed at the start of the first reported hour
    assert items["m5"]["EquipmentHeader"]["UnitInstallDateTime"] == "2025-12-06T05:00:00Z"
    assert items["m4"] == {"EquipmentHeader": {"Model": "L120H", "EquipmentID": "m4"}}
    m1 = items["m1"]
    end = "2025-12-06T05:56:00Z"          # the dormant cycle's end, T0 + 200 + 360
    assert {k: v["datetime"] for k, v in m1.items() if k != "EquipmentHeader"} == dict.fromkeys(
        ["CumulativeOperatingHours", "FuelUsed", "CumulativeLoadCount",
         "CumulativePayloadTotals"], end)
    # what is not measured is absent, never approximated: no idle (engine running,
    # machine still; a dormant cycle says nothing of the engine), no distance driven
    # (only the loaded distance r of the loading cycles is known)
    assert "CumulativeIdleHours" not in m1 and "Distance" not in m1
    assert m1["CumulativeLoadCount"]["Count"] == 3
    assert m1["CumulativePayloadTotals"] == {"datetime": end, "PayloadUnits": "kilogram",
                                             "Payload": 15000.0}       # 3 x 5 t
    assert m1["FuelUsed"] == {"datetime": end, "FuelUnits": "litre", "FuelConsumed": 0.4}
    # operating reports only: hours and fuel as of the end of the logged time, no cycle
    # counters (they have no instant to be dated by)
    m5 = items["m5"]
    assert set(m5) == {"EquipmentHeader", "CumulativeOperatingHours", "FuelUsed"}
    assert m5["CumulativeOperatingHours"] == {"datetime": "2025-12-06T05:30:00Z", "Hour": 0.5}
    assert m5["FuelUsed"]["FuelConsumed"] == 7.25


def test_the_schemas_refuse_what_the_standard_does_not_have(mixed):
    """The conformance check can fail: the old feed's deviations are each refused, in
    both representations."""
    page = aemp.snapshot(q(mixed), "http://h")[0]
    check_json(page)
    check_xml(aemp.to_xml(page))

    def broken(change):
        p = json.loads(json.dumps(page))
        change(p["Fleet"])
        return p
    item = 0                            # m1, the one with every section
    for change in (
            lambda f: f["Equipment"][item]["EquipmentHeader"].update(CustomerID="c"),
            lambda f: f["Equipment"][item]["CumulativePayloadTotals"].update(
                PayloadUnits="tonne"),
            lambda f: f["Equipment"][item]["FuelUsed"].update(FuelUnits="l"),
            lambda f: f.update(snapshotTime="2025-12-06T05:56:00"),        # no zone
            lambda f: f["Equipment"][item]["CumulativeLoadCount"].pop("datetime"),
            lambda f: f["Links"][0].update(rel="first"),
            lambda f: f["Equipment"][item].update(Hours={"datetime": f["snapshotTime"]}),
            lambda f: f["Links"].clear()):
        bad = broken(change)
        with pytest.raises(AssertionError):
            check_json(bad)
        with pytest.raises(AssertionError):
            check_xml(aemp.to_xml(bad))


def test_snapshot_time_is_now_and_counters_keep_their_own(tmp_path):
    """snapshotTime is when the snapshot is taken (UTC, Z), not the newest cycle's end:
    a cycle stamped in the future leaves it at now, and dates its own counters."""
    db = tmp_path / "t.duckdb"
    st = Store(db)
    future = dt.datetime.now(dt.UTC).timestamp() + 3600
    st.insert_cycles([("c", "m1", cyc(0, future))], T0)
    st.close()
    before = dt.datetime.now(dt.UTC).replace(microsecond=0)
    page = aemp.snapshot(q(db), "http://h")[0]["Fleet"]
    after = dt.datetime.now(dt.UTC)
    taken = dt.datetime.strptime(page["snapshotTime"], "%Y-%m-%dT%H:%M:%SZ").replace(
        tzinfo=dt.UTC)
    assert before <= taken <= after
    ends = dt.datetime.fromtimestamp(future + 30, dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    assert page["Equipment"][0]["CumulativeLoadCount"]["datetime"] == ends
    at = dt.datetime(2026, 1, 2, 3, 4, 5, 600000, tzinfo=dt.timezone(dt.timedelta(hours=2)))
    assert aemp.take(q(db), now=at).taken == "2026-01-02T01:04:05Z"


@pytest.mark.parametrize(("loads", "kg"), [
    ([], 0.0),                              # no loading cycle: zero, not missing
    ([0.001], 1.0),
    ([0.0005], 0.5),
    ([1.2345] * 3, 3703.5),                 # 3.7035 t: no binary rounding shows
    ([54.0], 54000.0),
    ([6.0] * 1000, 6_000_000.0),
])
def test_payload_is_in_kilograms(tmp_path, loads, kg):
    """CumulativePayloadTotals: the tonnes the cycles carried, times 1000, exactly."""
    db = tmp_path / "kg.duckdb"
    st = Store(db)
    rows = [("c", "m1", cyc(i, T0 + 40 * i, load=t)) for i, t in enumerate(loads)]
    rows.append(("c", "m1", cyc(len(loads), T0 + 40 * len(loads), "cleaning")))
    st.insert_cycles(rows, T0)
    st.close()
    for page in (aemp.snapshot(q(db), "http://h")[0],):
        item = check_json(page)["Fleet"]["Equipment"][0]
        assert item["CumulativePayloadTotals"]["Payload"] == kg
        assert item["CumulativeLoadCount"]["Count"] == len(loads)
        back = xml_as_json(check_xml(aemp.to_xml(page)))["Fleet"]["Equipment"][0]
        assert back["CumulativePayloadTotals"]["Payload"] == kg


def test_xml_numbers_are_decimals():
    """Every float goes into the XML as an xs:decimal, never with an exponent."""
    page = {"Fleet": {"version": "1", "snapshotTime": "2026-01-01T00:00:00Z",
                      "Links": [{"rel": "self", "href": "http://h/Fleet/1"}],
                      "Equipment": [{"EquipmentHeader": {"EquipmentID": "m1"},
                                     "CumulativeOperatingHours": {
                                         "datetime": "2026-01-01T00:00:00Z", "Hour": 1e-05},
                                     "CumulativePayloadTotals": {
                                         "datetime": "2026-01-01T00:00:00Z",
                                         "PayloadUnits": "kilogram", "Payload": 2.5e16}}]}}
    back = xml_as_json(check_xml(aemp.to_xml(page)))["Fleet"]["Equipment"][0]
    assert back["CumulativeOperatingHours"]["Hour"] == 1e-05
    assert back["CumulativePayloadTotals"]["Payload"] == 2.5e16


def test_hours_and_litres(tmp_path):
    """Hours are hours (seconds / 3600) and fuel litres, as the views count them."""
    db = tmp_path / "h.duckdb"
    st = Store(db)
    st.insert_cycles([("c", "m1", cyc(0, T0, length=1800, fuel=2.5)),
                      ("c", "m1", cyc(1, T0 + 1800, "dormant", length=5400, fuel=1.25))], T0)
    st.close()
    item = aemp.snapshot(q(db), "http://h")[0]["Fleet"]["Equipment"][0]
    assert item["CumulativeOperatingHours"]["Hour"] == 2.0
    assert "CumulativeIdleHours" not in item        # dormant time is not engine idle
    assert item["FuelUsed"]["FuelConsumed"] == 3.75


@pytest.mark.parametrize(("machines", "sizes"), [
    (0, [0]), (1, [1]), (100, [100]), (101, [100, 1]), (200, [100, 100]),
    (201, [100, 100, 1])])
def test_pages_of_one_hundred_with_complete_links(tmp_path, machines, sizes):
    """100 items a page; every page links self and last, prev and next where they are;
    an empty fleet is one page without equipment."""
    db = tmp_path / "p.duckdb"
    st = Store(db)
    for i in range(machines):
        st.upsert_machine(wire.Hello(1, "c", f"m{i:03d}", "L120", 6.0, "t"), T0)
    st.close()
    pages = aemp.snapshot(q(db), "http://127.0.0.1:8015")
    assert [len(p["Fleet"]["Equipment"]) for p in pages] == sizes
    n = len(sizes)
    for k, page in enumerate(pages, 1):
        check_json(page)
        check_xml(aemp.to_xml(page))
        want = [("self", k)] + ([("prev", k - 1)] if k > 1 else []) \
            + ([("next", k + 1)] if k < n else []) + [("last", n)]
        assert page["Fleet"]["Links"] == [
            {"rel": rel, "href": f"http://127.0.0.1:8015/Fleet/{i}"} for rel, i in want]
    ids = [i["EquipmentHeader"]["EquipmentID"] for p in pages for i in p["Fleet"]["Equipment"]]
    assert ids == [f"m{i:03d}" for i in range(machines)]


def test_file_output_removes_pages_left_from_a_longer_snapshot(tmp_path):
    db = tmp_path / "s.duckdb"
    st = Store(db)
    for i in range(101):
        st.upsert_machine(wire.Hello(1, "acme" if i else "solo", f"m{i:03d}", "L", 6.0, "t"),
                          T0)
    st.close()
    out = tmp_path / "out"
    assert cli("aemp", "--db", str(db), "--out", str(out)).returncode == 0
    assert sorted(p.name for p in (out / "Fleet").iterdir()) == [
        "1.json", "1.xml", "2.json", "2.xml"]
    page = json.loads((out / "Fleet" / "1.json").read_text())
    assert page["Fleet"]["Links"][1] == {"rel": "next",
                                         "href": (out / "Fleet" / "2.json").resolve().as_uri()}
    r = cli("aemp", "--db", str(db), "--out", str(out), "--customer", "solo")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (out / "Fleet").iterdir()) == ["1.json", "1.xml"]
    page = check_json(json.loads((out / "Fleet" / "1.json").read_text()))
    assert [i["EquipmentHeader"]["EquipmentID"] for i in page["Fleet"]["Equipment"]] == ["m000"]


def test_an_old_database_file_still_gives_a_snapshot(tmp_path):
    """A file from before the header columns (and before time zones), read-only as it
    is, directly and through the tenant sandbox: the header has what the file knows."""
    from tests.test_days import old_file
    db = tmp_path / "old.duckdb"
    old_file(db)
    for customer in (None, "c"):
        page = aemp.snapshot(lambda s, c=customer: run_sql(str(db), s, customer=c),
                             "http://h")[0]
        check_json(page)
        check_xml(aemp.to_xml(page))
        item = page["Fleet"]["Equipment"][0]
        assert item["EquipmentHeader"] == {"UnitInstallDateTime": "2026-03-02T23:30:00Z",
                                           "Model": "L120", "EquipmentID": "m1"}
        assert item["CumulativeLoadCount"]["Count"] == 1
    r = cli("aemp", "--db", str(db), "--out", str(tmp_path / "o"), "--oem", "Volvo")
    assert r.returncode == 0, r.stderr
    page = json.loads((tmp_path / "o" / "Fleet" / "1.json").read_text())
    assert page["Fleet"]["Equipment"][0]["EquipmentHeader"]["OEMName"] == "Volvo"
    # setting a field opens the file for writing: the columns are added, the rows kept
    from tests.test_days import machines_cli
    r = machines_cli(db, "--serial", "m1", "S-1")
    assert (r.returncode, r.stdout.strip()) == (0, "machine m1: serial number S-1"), r.stderr
    header = aemp.snapshot(q(db), "http://h")[0]["Fleet"]["Equipment"][0]["EquipmentHeader"]
    assert header == {"UnitInstallDateTime": "2026-03-02T23:30:00Z", "Model": "L120",
                      "EquipmentID": "m1", "SerialNumber": "S-1"}


def test_oem_option_is_a_fallback_only(mixed, tmp_path):
    out = tmp_path / "o"
    r = cli("aemp", "--db", str(mixed), "--out", str(out), "--oem", "Acme Loaders")
    assert r.returncode == 0, r.stderr
    page = json.loads((out / "Fleet" / "1.json").read_text())
    assert [i["EquipmentHeader"].get("OEMName") for i in page["Fleet"]["Equipment"]] == [
        "Volvo", "Acme Loaders", "Acme Loaders", "Acme Loaders", "Acme Loaders"]


@pytest.mark.parametrize(("args", "msg"), [
    (("--oem", "x\ty"), "error: --oem: oem_name 'x\\ty': expected printable text"),
    (("--oem", "x" * 65), "error: --oem: oem_name"),
    (("--base-url", "ftp://h/x"), "error: --base-url: base URL 'ftp://h/x': expected"),
    (("--base-url", "office.example"), "error: --base-url: base URL 'office.example'"),
    (("--base-url", "https://h/?page=1"), "error: --base-url: base URL"),
])
def test_aemp_bad_options(mixed, tmp_path, args, msg):
    r = cli("aemp", "--db", str(mixed), "--out", str(tmp_path / "o"), *args)
    assert r.returncode == 2 and r.stderr.startswith(msg), r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_negotiate():
    n = aemp_http.negotiate
    # XML unless JSON is asked for: no Accept and */* (requests' default) get XML
    assert n(None) == n("") == n("*/*") == n("application/xml") == "application/xml"
    assert n("application/json") == "application/json" and n("text/xml") == "text/xml"
    assert n("text/*") == "text/xml" and n("application/*") == "application/xml"
    assert n("application/json, */*") == "application/json"    # the explicit one
    assert n("application/json;q=0.5, application/xml") == "application/xml"
    assert n("application/xml;q=0.4, application/json;q=0.9") == "application/json"
    assert n("application/xml;q=0, text/xml;q=0, */*") == "application/json"
    assert n("TEXT/XML; charset=utf-8") == "text/xml"
    for refused in ("text/html", "application/json;q=0", "image/*", "nonsense",
                    "application/xml;q=0, application/json;q=0, text/xml;q=0",
                    "*/*;q=0"):
        assert n(refused) is None, refused


@pytest.fixture
def server(mixed):
    """serve_snapshot on a free loopback port in this process; its base URL."""
    stop, url = threading.Event(), []
    t = threading.Thread(target=aemp_http.serve_snapshot, args=(q(mixed), "127.0.0.1", 0, stop),
                         kwargs={"ready": url.append, "refresh": 0.0}, daemon=True)
    t.start()
    try:
        for _ in range(200):
            if url or not t.is_alive():
                break
            t.join(0.05)
        assert url, "the AEMP server did not start"
        yield url[0].rsplit("/Fleet/", 1)[0]
    finally:
        stop.set()
        t.join(10)
    assert not t.is_alive()


def get(url, accept=None, method="GET", host=None):
    req = urllib.request.Request(url, method=method)
    if accept is not None:
        req.add_header("Accept", accept)
    if host is not None:
        req.add_header("Host", host)
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


def test_http_content_negotiation(server, mixed):
    """XML unless JSON is asked for: no Accept, */*, application/xml or text/xml get XML,
    Accept: application/json or ?format=json JSON, both conforming and the same data;
    ?format=xml wins over Accept; a type neither covers 406; links absolute from the
    address served on."""
    code, h, body = get(f"{server}/Fleet/1", "application/xml")
    assert code == 200 and h["Content-Type"] == "application/xml; charset=utf-8"
    assert h["Vary"] == "Accept"
    as_xml = xml_as_json(check_xml(body))
    for accept, ctype in (("text/xml", "text/xml"), (None, "application/xml"),
                          ("*/*", "application/xml"), ("application/*", "application/xml")):
        code, h, body = get(f"{server}/Fleet/1", accept)
        assert code == 200 and h["Content-Type"] == f"{ctype}; charset=utf-8", accept
        check_xml(body)
    code, h, body = get(f"{server}/Fleet/1?format=xml", "application/json")
    assert code == 200 and h["Content-Type"] == "application/xml; charset=utf-8"
    assert get(f"{server}/Fleet/1?format=yaml")[0] == 406
    for url, accept in ((f"{server}/Fleet/1", "application/json"),
                        (f"{server}/Fleet/1", "application/json, text/xml;q=0.5"),
                        (f"{server}/Fleet/1?format=json", None),
                        (f"{server}/Fleet/1?format=JSON", "application/xml")):
        code, h, body = get(url, accept)
        assert code == 200 and h["Content-Type"] == "application/json", accept
        as_json = check_json(json.loads(body))
    as_xml["Fleet"]["snapshotTime"] = as_json["Fleet"]["snapshotTime"]
    assert as_xml == as_json
    assert as_json["Fleet"]["Links"][0] == {"rel": "self", "href": f"{server}/Fleet/1"}
    code, h, body = get(f"{server}/Fleet/1", "text/html")
    assert code == 406 and "application/xml" in json.loads(body)["error"]
    code, h, body = get(f"{server}/Fleet/1", "text/html;q=0.9, application/json;q=0.1")
    assert code == 200 and h["Content-Type"] == "application/json"
    code, h, body = get(f"{server}/Fleet/1", "application/xml", method="HEAD")
    assert code == 200 and body == b"" and h["Content-Type"].startswith("application/xml")
    assert get(f"{server}/Fleet/1", "application/xml", method="POST")[0] == 405
    assert get(f"{server}/Fleet/2", "application/xml")[0] == 404


def test_http_links_ignore_the_host_header(server):
    """The links start with the address served on, whatever Host a client sends (a
    client's header must not decide where cached pages send the next reader); serving
    on every address without --base-url is refused (no address to link to)."""
    for host in ("fleet.office.example:8443", "evil.example/phish?", "a b", "x" * 300):
        _, _, body = get(f"{server}/Fleet/1", "application/json", host=host)
        assert json.loads(body)["Fleet"]["Links"][0]["href"] == f"{server}/Fleet/1", host
    with pytest.raises(ValueError, match="needs --base-url"):
        aemp_http.serve_snapshot(lambda q: None, "0.0.0.0", 0, threading.Event())


def test_http_base_url_overrides_the_host(mixed):
    stop, url = threading.Event(), []
    t = threading.Thread(target=aemp_http.serve_snapshot, args=(q(mixed), "127.0.0.1", 0, stop),
                         kwargs={"ready": url.append, "base_url": "https://proxy.example/aemp/",
                                 "oem": "Acme"}, daemon=True)
    t.start()
    try:
        for _ in range(200):
            if url or not t.is_alive():
                break
            t.join(0.05)
        _, _, body = get(url[0], "application/json", host="elsewhere.example")
        fleet = check_json(json.loads(body))["Fleet"]
        assert fleet["Links"][0]["href"] == "https://proxy.example/aemp/Fleet/1"
        assert fleet["Equipment"][1]["EquipmentHeader"]["OEMName"] == "Acme"
    finally:
        stop.set()
        t.join(10)


def test_machines_sets_the_header_fields(mixed):
    """machines --oem/--serial/--pin set the registry's header fields ("" clears one),
    listed by machines; bad input is one error line, exit 2, nothing changed."""
    from tests.test_days import machines_cli
    r = machines_cli(mixed, "--oem", "m2", "Volvo", "--serial", "m2", "SN-2",
                     "--pin", "m2", "PIN-2", "--oem", "m4", "Liebherr")
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == ["machine m2: OEM name Volvo",
                                     "machine m4: OEM name Liebherr",
                                     "machine m2: serial number SN-2", "machine m2: PIN PIN-2"]
    rows = {json.loads(x)["machine_id"]: json.loads(x)
            for x in machines_cli(mixed, "--json").stdout.splitlines()}
    assert [rows["m2"][k] for k in ("oem_name", "serial_number", "pin")] == [
        "Volvo", "SN-2", "PIN-2"]
    r = machines_cli(mixed, "--pin", "m2", "")
    assert (r.returncode, r.stdout.strip()) == (0, "machine m2: PIN cleared")
    header = aemp.snapshot(q(mixed), "http://h")[0]["Fleet"]["Equipment"][1]["EquipmentHeader"]
    assert header == {"UnitInstallDateTime": "2025-12-06T05:46:40Z", "OEMName": "Volvo",
                      "Model": "L120H", "EquipmentID": "m2", "SerialNumber": "SN-2"}
    for args, msg in ((("--pin", "m9", "X"), "error: no machine 'm9' in the registry"),
                      (("--serial", "m2", " SN"), "error: --serial m2: serial_number ' SN'"),
                      (("--oem", "m2", "a\nb"), "error: --oem m2: oem_name 'a\\nb'"),
                      (("--pin", "m2", "P" * 65), "error: --pin m2: pin 'PPPP"),
                      (("--oem", "../x", "V"), "error: machine id '../x' is not an id")):
        r = machines_cli(mixed, *args)
        assert r.returncode == 2 and r.stderr.startswith(msg), (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1
    rows = {json.loads(x)["machine_id"]: json.loads(x)
            for x in machines_cli(mixed, "--json").stdout.splitlines()}
    assert [rows["m2"][k] for k in ("oem_name", "serial_number", "pin")] == [
        "Volvo", "SN-2", None]


def test_admin_request_sets_a_field(tmp_path):
    """The collector's admin request (collector/admin.py) for a header field, and its
    refusals, on a Store as the ingest thread applies it."""
    from collector.ingest.admin import apply
    st = Store(tmp_path / "a.duckdb")
    try:
        st.upsert_machine(wire.Hello(1, "c", "m1", "L120", 6.0, "t"), T0)
        assert apply(st, {"op": "set_field", "machine": "m1", "field": "pin",
                          "value": "P1"}) == "machine m1: PIN P1"
        for bad, msg in (({"op": "set_field", "machine": "m1", "field": "model",
                           "value": "x"}, "unknown machine field 'model'"),
                         ({"op": "set_field", "machine": "m1", "field": "pin", "value": 5},
                          "set_field needs"),
                         ({"op": "set_field", "machine": "m2", "field": "pin", "value": "x"},
                          "no machine 'm2'"),
                         ({"op": "drop"}, "unknown admin request")):
            with pytest.raises(ValueError, match=msg):
                apply(st, bad)
        assert apply(st, {"op": "set_field", "machine": "m1", "field": "pin",
                          "value": None}) == "machine m1: PIN cleared"
        assert st.con.execute("SELECT pin FROM machines").fetchall() == [(None,)]
        # the agent's next hello keeps what the office set
        st.set_machine_field("m1", "oem_name", "Volvo")
        st.upsert_machine(wire.Hello(1, "c", "m1", "L150", 6.0, "t2"), T0 + 1)
        assert st.con.execute("SELECT model, oem_name FROM machines").fetchall() == [
            ("L150", "Volvo")]
    finally:
        st.close()


def test_header_fields_through_a_running_collector(tmp_path):
    """While `serve` holds the file, machines --oem/--serial/--pin go through the
    collector, and `aemp --out` (reading through it) shows them."""
    from tests.fleet import Procs, free_port
    from tests.test_days import machines_cli
    db = tmp_path / "f.duckdb"
    st = Store(db)
    st.upsert_machine(wire.Hello(1, "c", "m1", "L120", 6.0, "t"), T0)
    st.insert_cycles([("c", "m1", cyc(0, T0))], T0)
    st.close()
    procs = Procs(tmp_path)
    try:
        col = procs.collector(db, free_port())
        r = machines_cli(db, "--oem", "m1", "Volvo", "--serial", "m1", "S1", "--pin", "m1",
                         "P1")
        assert r.returncode == 0, r.stderr
        assert r.stdout.splitlines() == ["machine m1: OEM name Volvo",
                                         "machine m1: serial number S1", "machine m1: PIN P1"]
        r = machines_cli(db, "--pin", "m9", "X")
        assert r.returncode == 2 and r.stderr.startswith("error: no machine 'm9'"), r.stderr
        out = tmp_path / "out"
        r = cli("aemp", "--db", str(db), "--out", str(out))
        assert r.returncode == 0, r.stderr
        page = check_json(json.loads((out / "Fleet" / "1.json").read_text()))
        assert page["Fleet"]["Equipment"][0]["EquipmentHeader"] == {
            "UnitInstallDateTime": "2025-12-06T05:46:40Z", "OEMName": "Volvo",
            "Model": "L120", "EquipmentID": "m1", "SerialNumber": "S1", "PIN": "P1"}
        check_xml((out / "Fleet" / "1.xml").read_bytes())
        assert procs.term(col) == 0
    finally:
        procs.cleanup()



def _drip(s, stop: threading.Event, cut: list) -> None:
    """Send a request's head one byte every 0.2 s: at most 40 bytes (8 s), ended early
    by ``stop`` or by the server closing the socket."""
    for b in b"GET /Fleet/1 HTTP/1.1\r\nX-Slow: " + b"a" * 18:
        if stop.wait(0.2):
            return
        try:
            s.send(bytes([b]))
        except OSError:
            cut.append(True)
            return


def _first_answer(url: str, within: float) -> tuple[int | None, float]:
    """The first status an honest GET gets, retried while refused, and after how long."""
    import time
    t0 = time.monotonic()
    while time.monotonic() - t0 < within:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                return r.status, time.monotonic() - t0
        except OSError:
            time.sleep(0.1)                  # refused while the slots are held
    return None, time.monotonic() - t0


def test_http_dripping_clients_cannot_hold_the_slots(mixed, monkeypatch):
    """Clients that drip one header byte at a time (each read well inside the per-read
    timeout) fill every slot; the whole-request deadline closes them, and an honest
    request is answered within a few seconds."""
    import socket
    import time
    monkeypatch.setattr(aemp_http, "MAX_CONNECTIONS", 4)
    monkeypatch.setattr(aemp_http, "REQUEST_DEADLINE", 1.5)
    stop, url, drip_stop = threading.Event(), [], threading.Event()
    t = threading.Thread(target=aemp_http.serve_snapshot, args=(q(mixed), "127.0.0.1", 0, stop),
                         kwargs={"ready": url.append}, daemon=True)
    t.start()
    drippers, cut = [], []
    try:
        for _ in range(200):
            if url or not t.is_alive():
                break
            t.join(0.05)
        host, port = url[0].split("/")[2].split(":")
        socks = [socket.create_connection((host, int(port))) for _ in range(4)]
        drippers = [threading.Thread(target=_drip, args=(s, drip_stop, cut), daemon=True)
                    for s in socks]
        for d in drippers:
            d.start()
        time.sleep(0.3)
        status, took = _first_answer(url[0], 4)
        assert status == 200 and took < 3.5, f"no honest answer within 3.5 s ({took:.1f})"
        for s in socks:
            s.settimeout(2)
            try:
                assert s.recv(1) == b""      # closed by the server
            except ConnectionResetError:
                pass
    finally:
        drip_stop.set()
        for d in drippers:
            d.join(5)
        stop.set()
        t.join(10)


@pytest.fixture
def busy(tmp_path):
    """m1 with 250 loading cycles (5, 6, 7 t in turn) and 3 operating hours; m2 idle."""
    db = tmp_path / "s.duckdb"
    st = Store(db)
    st.upsert_machine(wire.Hello(1, "c", "m2", "L120H", 6.0, "t"), T0)
    st.insert_cycles([("c", "m1", cyc(i, T0 + 40 * i, load=5.0 + i % 3)) for i in range(250)]
                     + [("c", "m1", cyc(250, T0 + 40 * 250, "dormant", length=600))], T0)
    hour0 = int(T0 // 3600 * 3600)
    st.upsert_operating([("c", "m1", wire.OperatingHour("s", hour0 + 3600 * h, 3000.0, 2800.0,
                                                       9.5)) for h in range(3)]
                        + [("c", "m1", wire.OperatingHour("live", hour0, 3600.0, 3000.0, 1.0))],
                        T0)
    st.close()
    return db


def serving(db):
    """serve_snapshot on a free loopback port in this process: (base URL, stop)."""
    stop, url = threading.Event(), []
    t = threading.Thread(target=aemp_http.serve_snapshot, args=(q(db), "127.0.0.1", 0, stop),
                         kwargs={"ready": url.append, "refresh": 0.0}, daemon=True)
    t.start()
    for _ in range(200):
        if url or not t.is_alive():
            break
        t.join(0.05)
    assert url, "the AEMP server did not start"

    def end():
        stop.set()
        t.join(10)
        assert not t.is_alive()
    return url[0].rsplit("/Fleet/", 1)[0], end


def messages(doc: etree._Element) -> tuple[dict[str, str], list[dict]]:
    """A series page's links (rel -> href) and points (datetime and leaves)."""
    links = {el.findtext(f"{{{NS}}}rel"): el.findtext(f"{{{NS}}}href")
             for el in doc if etree.QName(el).localname == "Links"}
    points = [{"datetime": el.get("datetime"),
               **{etree.QName(k).localname: k.text for k in el}}
              for el in doc if etree.QName(el).localname != "Links"]
    return links, points


def test_time_series_with_paging(busy):
    """The standard's time series: 100 points a page with self/prev/next/last, XML by
    default and conforming, JSON when asked; every point cumulative, the last equal to
    the snapshot's value; the window filters by the points' instants."""
    base, end = serving(busy)
    try:
        start, stop = "2025-12-06T00:00:00Z", "2025-12-07T00:00:00Z"
        url = f"{base}/Fleet/Equipment/ID/m1/CumulativeLoadCount/{start}/{stop}"
        pages = []
        for k in (1, 2, 3):
            code, h, body = get(f"{url}/{k}")
            assert code == 200 and h["Content-Type"] == "application/xml; charset=utf-8"
            doc = check_xml(body)
            assert etree.QName(doc).localname == "CumulativeLoadCountMessages"
            assert doc.get("version") == "20161201"
            pages.append(messages(doc))
        assert [len(p) for _, p in pages] == [100, 100, 50]
        assert pages[0][0] == {"self": f"{url}/1", "next": f"{url}/2", "last": f"{url}/3"}
        assert pages[1][0] == {"self": f"{url}/2", "prev": f"{url}/1", "next": f"{url}/3",
                               "last": f"{url}/3"}
        assert pages[2][0] == {"self": f"{url}/3", "prev": f"{url}/2", "last": f"{url}/3"}
        points = [pt for _, p in pages for pt in p]
        assert [int(pt["Count"]) for pt in points] == list(range(1, 251))
        assert points[0]["datetime"] == "2025-12-06T05:47:10Z"      # the first cycle's end
        assert get(f"{url}/4")[0] == 404
        assert messages(check_xml(get(url)[2])) == pages[0]           # the page defaults to 1
        snap = aemp.snapshot(q(busy), base)[0]["Fleet"]["Equipment"][0]
        code, _, body = get(f"{url.replace('CumulativeLoadCount', 'CumulativePayloadTotals')}/3",
                            "application/json")
        last = json.loads(body)["CumulativePayloadTotalsMessages"]["CumulativePayloadTotals"][-1]
        assert last["Payload"] == snap["CumulativePayloadTotals"]["Payload"] == 1499000.0
        assert last["PayloadUnits"] == "kilogram"
        # hours and fuel: a point per measured hour (two sources of one hour summed), at
        # the end of its logged time; the last equals the snapshot
        code, _, body = get(f"{base}/Fleet/Equipment/ID/m1/CumulativeOperatingHours/"
                            f"{start}/{stop}/1")
        _, hours = messages(check_xml(body))
        assert [pt["Hour"] for pt in hours] == ["1.83", "2.67", "3.5"]
        assert hours[-1]["datetime"] == "2025-12-06T07:50:00Z"
        assert float(hours[-1]["Hour"]) == snap["CumulativeOperatingHours"]["Hour"]
        _, fuel = messages(check_xml(get(f"{base}/Fleet/Equipment/ID/m1/FuelUsed/"
                                         f"{start}/{stop}/1")[2]))
        assert [pt["FuelConsumed"] for pt in fuel] == ["10.5", "20.0", "29.5"]
        # a window: only its points, still counted from the first cycle
        code, _, body = get(f"{base}/Fleet/Equipment/ID/m1/CumulativeLoadCount/"
                            "2025-12-06T06:00:00Z/2025-12-06T06:10:00+00:00/1")
        links, pts = messages(check_xml(body))
        assert [int(p["Count"]) for p in pts] == list(range(21, 36))   # cycles 20 to 34
        assert links["self"].endswith("/2025-12-06T06:00:00Z/2025-12-06T06:10:00Z/1")
        # no point in the window: one page, no points; a machine without data alike
        for path in ("m1/CumulativeLoadCount/2020-01-01T00:00:00Z/2020-01-02T00:00:00Z/1",
                     "m2/CumulativeOperatingHours/2025-12-06T00:00:00Z/2025-12-07T00:00:00Z/1"):
            links, pts = messages(check_xml(get(f"{base}/Fleet/Equipment/ID/{path}")[2]))
            assert pts == [] and links["self"] == links["last"], path
    finally:
        end()


def test_time_series_refusals(busy):
    """Unknown series or machine 404 (naming what is served), a bad instant or window
    400, a machine id that is no id (a quote for the SQL) 400: one JSON error each."""
    base, end = serving(busy)
    day = "2025-12-06T00:00:00Z/2025-12-07T00:00:00Z/1"
    try:
        for path, code, msg in (
                (f"m1/Distance/{day}", 404, "no time series 'Distance'; served: "
                                            "CumulativeOperatingHours, FuelUsed"),
                (f"m1/CumulativeIdleHours/{day}", 404, "no time series"),
                (f"m9/CumulativeLoadCount/{day}", 404, "no equipment 'm9'"),
                (f"m1'%20OR%201=1--/CumulativeLoadCount/{day}", 400, "is not an id"),
                ("m1/CumulativeLoadCount/yesterday/2025-12-07T00:00:00Z/1", 400,
                 "startDateUTC 'yesterday': expected an ISO 8601 UTC instant"),
                ("m1/CumulativeLoadCount/2025-12-06T00:00:00/2025-12-07T00:00:00Z/1", 400,
                 "startDateUTC"),
                ("m1/CumulativeLoadCount/2025-12-07T00:00:00Z/2025-12-06T00:00:00Z/1", 400,
                 "startDateUTC is after endDateUTC"),
                (f"m1/CumulativeLoadCount/{day[:-2]}/0", 404, "no page 0")):
            c, h, body = get(f"{base}/Fleet/Equipment/ID/{path}")
            assert c == code and h["Content-Type"] == "application/json", (path, c)
            assert msg in json.loads(body)["error"], (path, body)
    finally:
        end()


def test_time_series_keep_to_the_customer(busy):
    """With --customer (the tenant sandbox), another customer's machine has no series:
    404 as for a machine that does not exist, its data never read."""
    st = Store(busy)
    st.insert_cycles([("d", "m3", cyc(0, T0))], T0)
    st.close()
    stop, url = threading.Event(), []
    t = threading.Thread(target=aemp_http.serve_snapshot,
                         args=(lambda s: run_sql(str(busy), s, 1_000_000, customer="c"),
                               "127.0.0.1", 0, stop),
                         kwargs={"ready": url.append, "refresh": 0.0}, daemon=True)
    t.start()
    try:
        for _ in range(200):
            if url or not t.is_alive():
                break
            t.join(0.05)
        base = url[0].rsplit("/Fleet/", 1)[0]
        day = "2025-12-06T00:00:00Z/2025-12-07T00:00:00Z/1"
        code, _, body = get(f"{base}/Fleet/Equipment/ID/m3/CumulativeLoadCount/{day}")
        assert code == 404 and json.loads(body)["error"] == "no equipment 'm3'"
        code, _, body = get(f"{base}/Fleet/Equipment/ID/m1/CumulativeLoadCount/{day}")
        assert code == 200 and len(messages(check_xml(body))[1]) == 100
    finally:
        stop.set()
        t.join(10)
