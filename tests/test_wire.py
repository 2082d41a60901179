"""Wire schema: golden bytes, schema evolution both ways, errors that say what is wrong."""

from __future__ import annotations

import msgspec
import pytest

from shared import wire

SUMMARY = wire.CycleSummary(seq=42, kind="short_loading", start=1765700000.5, end=1765700031.25,
                            events="flbfub", distance=3.5, load=5.25, fuel=0.0625, edits=0,
                            operator="anna")


def test_golden_bytes_are_pinned():
    """A change to these bytes is a wire-format change: bump SCHEMA_VERSION on purpose."""
    assert wire.SCHEMA_VERSION == 5
    batch = wire.IngestBatch(5, "acme", "L120-1", [SUMMARY_V4], [HOUR], [LOG])
    b = wire.encode(batch)
    assert b.hex() == GOLDEN_V5
    assert wire.decode(b) == batch


def test_schema_4_batches_still_decode():
    got = wire.decode(bytes.fromhex(GOLDEN))
    assert got == wire.IngestBatch(4, "acme", "L120-1", [SUMMARY_V4], [HOUR])
    assert got.logs == []


class BatchV4(msgspec.Struct, array_like=True, frozen=True, tag="batch"):
    """What a schema-4 collector decodes: no logs."""

    v: int
    customer: str
    machine: str
    cycles: list[wire.CycleSummary]
    operating: list[wire.OperatingHour] = []


class HelloV4(msgspec.Struct, array_like=True, frozen=True, tag="hello"):
    v: int
    customer: str
    machine: str
    model: str
    max_load: float
    software: str
    acked: list[tuple[int, int]] = []


def test_schema_5_to_a_schema_4_peer():
    """An older collector ignores a batch's logs and a hello's ask; an older agent the
    ack's logs (its reply then reads as: the collector knows none of them)."""
    got = msgspec.msgpack.decode(bytes.fromhex(GOLDEN_V5), type=BatchV4)
    assert got == BatchV4(5, "acme", "L120-1", [SUMMARY_V4], [HOUR])
    hello = wire.Hello(5, "acme", "m1", "L", 6.0, "x", [(0, 41)], ["ab12"], [LOG])
    assert wire.encode(hello).hex() == ("9aa568656c6c6f05a461636d65a26d31a14ccb4018000000000000"
                                        "a178 9192002991a461623132 9192a461623132"
                                        "cb41da4f9ba0200000".replace(" ", ""))
    assert msgspec.msgpack.decode(wire.encode(hello), type=HelloV4) == HelloV4(
        5, "acme", "m1", "L", 6.0, "x", [(0, 41)])
    old_hello = wire.decode(msgspec.msgpack.encode(HelloV4(4, "acme", "m1", "L", 6.0, "x")))
    assert old_hello == wire.Hello(4, "acme", "m1", "L", 6.0, "x") and old_hello.ask == []
    ack = wire.Ack(5, 0, 0, max_seq=41, instance="ab", logs=[LOG])
    assert msgspec.msgpack.decode(wire.encode(ack), type=AckV2) == AckV2(5, 0, 0)
    assert wire.decode(wire.encode(ack)) == ack


HOUR = wire.OperatingHour("log:ab12", 1765699200, 3540.5, 3100.25, 21.5)
LOG = ("ab12", 1765699200.5)
#: schema 4: the load's standard deviation appended
SUMMARY_V4 = msgspec.structs.replace(SUMMARY, load_sd=0.125)

# [tag "batch", v 4, "acme", "L120-1", [[42, "short_loading", start, end, "flbfub",
#   3.5, 5.25, 0.0625, 0, "anna", 0.125]], [["log:ab12", 1765699200, 3540.5, 3100.25, 21.5]]]
GOLDEN = ("96 a56261746368 04 a461636d65 a64c3132302d31 91 9b 2a ad73686f72745f6c6f6164696e67"
          " cb41da4f9c68200000 cb41da4f9c6fd00000 a6666c62667562 cb400c000000000000"
          " cb4015000000000000 cb3fb0000000000000 00 a4616e6e61 cb3fc0000000000000"
          " 91 95 a86c6f673a61623132 ce693e6e80 cb40aba90000000000 cb40a8388000000000"
          " cb4035800000000000").replace(" ", "")

#: schema 5: the spool's replayed logs appended, [["ab12", 1765699200.5]]
GOLDEN_V5 = GOLDEN.replace("96", "97", 1).replace("a5626174636804", "a5626174636805", 1) + (
    "91 92 a461623132 cb41da4f9ba0200000".replace(" ", ""))

#: what a schema-2/3 agent sent (no load_sd): still decoded, load_sd None (NULL in the
#: cycles table)
GOLDEN_V2 = ("96 a56261746368 02 a461636d65 a64c3132302d31 91 9a 2a ad73686f72745f6c6f6164696e67"
          " cb41da4f9c68200000 cb41da4f9c6fd00000 a6666c62667562 cb400c000000000000"
          " cb4015000000000000 cb3fb0000000000000 00 a4616e6e61"
          " 91 95 a86c6f673a61623132 ce693e6e80 cb40aba90000000000 cb40a8388000000000"
          " cb4035800000000000").replace(" ", "")

#: what a schema-1 agent sent (no operating hours): still decoded, with none
GOLDEN_V1 = ("95 a56261746368 01 a461636d65 a64c3132302d31 91 9a 2a"
             " ad73686f72745f6c6f6164696e67 cb41da4f9c68200000 cb41da4f9c6fd00000"
             " a6666c62667562 cb400c000000000000 cb4015000000000000 cb3fb0000000000000 00"
             " a4616e6e61").replace(" ", "")


def test_schema_2_summaries_without_load_sd_still_decode():
    got = wire.decode(bytes.fromhex(GOLDEN_V2))
    assert got == wire.IngestBatch(2, "acme", "L120-1", [SUMMARY], [HOUR])
    assert got.cycles[0].load_sd is None


def test_schema_1_batches_still_decode():
    got = wire.decode(bytes.fromhex(GOLDEN_V1))
    assert got == wire.IngestBatch(1, "acme", "L120-1", [SUMMARY]) and got.operating == []


def test_summary_is_small():
    assert len(msgspec.msgpack.encode(SUMMARY)) < 120


class SummaryV2(msgspec.Struct, array_like=True, frozen=True):
    """What a newer agent might send: one field appended, with a default."""

    seq: int
    kind: str
    start: float
    end: float
    events: str
    distance: float | None
    load: float | None
    fuel: float
    edits: int = 0
    operator: str | None = None
    load_sd: float | None = None
    bucket_fill: float | None = None


class BatchV2(msgspec.Struct, array_like=True, frozen=True, tag="batch"):
    v: int
    customer: str
    machine: str
    cycles: list[SummaryV2]
    operating: list[wire.OperatingHour] = []
    logs: list[tuple[str, float]] = []
    agent_build: str = ""


def test_newer_agent_older_collector():
    newer = BatchV2(6, "acme", "m1", [SummaryV2(**msgspec.structs.asdict(SUMMARY),
                                               bucket_fill=0.93)], [HOUR], [LOG], "3.0.1")
    got = wire.decode(msgspec.msgpack.encode(newer))
    assert isinstance(got, wire.IngestBatch) and got.v == 6 and got.operating == [HOUR]
    assert got.logs == [LOG]
    assert got.cycles[0] == SUMMARY          # the appended fields are ignored


class SummaryV3(msgspec.Struct, array_like=True, frozen=True):
    """What a schema-3 collector decodes: no load_sd."""

    seq: int
    kind: str
    start: float
    end: float
    events: str
    distance: float | None
    load: float | None
    fuel: float
    edits: int = 0
    operator: str | None = None


def test_schema_4_summary_to_a_schema_3_collector():
    got = msgspec.msgpack.Decoder(SummaryV3).decode(msgspec.msgpack.encode(SUMMARY_V4))
    assert msgspec.structs.asdict(got) == {k: v for k, v in
                                           msgspec.structs.asdict(SUMMARY).items()
                                           if k != "load_sd"}


def test_older_agent_newer_collector():
    dec = msgspec.msgpack.Decoder(BatchV2)
    got = dec.decode(wire.encode(wire.IngestBatch(1, "acme", "m1", [SUMMARY])))
    assert got.cycles[0].bucket_fill is None and got.agent_build == ""


@pytest.mark.parametrize("payload,needle", [
    (b"\xc1\xc1\xc1", "undecodable"),
    (wire.encode(wire.IngestBatch(1, "a", "m", [SUMMARY]))[:-5], "undecodable"),
    (msgspec.msgpack.encode(["nonsense", 1]), "Invalid value 'nonsense'"),
    (msgspec.msgpack.encode(["batch", 1, "a", "m", [[1, 2]]]),
     "Expected `array` of at least length 8, got 2 - at `$[4][0]`"),
])
def test_bad_messages_say_what_and_where(payload, needle):
    with pytest.raises(wire.WireError) as ei:
        wire.decode(payload)
    assert needle in str(ei.value)


def test_implausible_summaries():
    now = 1765700100.0
    ok = wire.check_summary(SUMMARY, now)
    assert ok is None
    for sd in (0.0, 200.0, None):       # the bounds themselves are plausible
        assert wire.check_summary(msgspec.structs.replace(SUMMARY, load_sd=sd), now) is None
    for change, needle in [({"start": float("nan")}, "start is not finite"),
                           ({"load": -1.0}, "load -1.0 t outside"),
                           ({"load_sd": -0.01}, "load_sd -0.01 t outside 0..200"),
                           ({"load_sd": 200.5}, "load_sd 200.5 t outside 0..200"),
                           ({"load_sd": float("inf")}, "load_sd is not finite"),
                           ({"start": 1.0e8, "end": 1.0e8 + 5}, "outside 2000-01-01"),
                           ({"start": now + 5e6, "end": now + 5e6 + 1}, "outside 2000"),
                           ({"end": 1765699999.0}, "before start"),
                           ({"fuel": -0.1}, "fuel -0.1 l outside 0..1000"),
                           ({"seq": -3}, "seq -3 outside 0..")]:
        assert needle in wire.check_summary(msgspec.structs.replace(SUMMARY, **change), now)
    # a cycle lasts at most a week: a night's dormant cycle (10 h) is plausible
    start = SUMMARY.start
    for length, why in ((10 * 3600.0, None), (7 * 86400.0, None),
                        (7 * 86400.0 + 1, "cycle longer than a week")):
        c = msgspec.structs.replace(SUMMARY, end=start + length)
        assert wire.check_summary(c, start + 8 * 86400) == why, length


def test_key_space():
    assert wire.keys.ingest("acme", "L120-1") == "fleet/acme/L120-1/ingest"
    assert wire.keys.parse("fleet/acme/L120-1/status") == ("acme", "L120-1", "status")
    with pytest.raises(ValueError, match="is not an id"):
        wire.keys.ingest("acme/x", "m")
    with pytest.raises(wire.WireError):
        wire.keys.parse("fleet/acme/ingest")


@pytest.mark.parametrize("hour,why", [
    (wire.OperatingHour("log:a", 1765699200, 3600.0, 3000.0, 20.0), None),
    (wire.OperatingHour("log:a", 1765699201, 10.0, 10.0, 0.1), "not the start of an hour"),
    (wire.OperatingHour("log:a", 1765699200, 4000.0, 10.0, 0.1), "do not fit"),
    (wire.OperatingHour("log:a", 1765699200, 100.0, 200.0, 0.1), "do not fit"),
    (wire.OperatingHour("log:a", 1765699200, float("nan"), 0.0, 0.1), "finite"),
    (wire.OperatingHour("log:a", 1765699200, 10.0, 10.0, -1.0), "finite number >= 0"),
    (wire.OperatingHour("log:a", 1765699200, 10.0, 10.0, 5000.0), "l of fuel"),
    (wire.OperatingHour("", 1765699200, 10.0, 10.0, 1.0), "source"),
    (wire.OperatingHour("log:a", 4_000_000_000, 10.0, 10.0, 1.0), "now + 1 day"),
])
def test_implausible_operating_hours_are_named(hour, why):
    got = wire.check_operating(hour, 1765700000.0)
    assert got is None if why is None else why in got


class AckV2(msgspec.Struct, array_like=True, frozen=True, tag="ack"):
    """The acknowledgement as a schema-2 agent decodes it."""

    v: int
    stored: int
    duplicates: int
    rejected: list[tuple[int, str]] = []


def test_schema_3_hello_and_ack_both_ways():
    new = wire.Ack(3, 0, 0, max_seq=41, missing=[(5, 9)], conflicts=[3], instance="ab")
    assert msgspec.msgpack.decode(wire.encode(new), type=AckV2) == AckV2(3, 0, 0)
    old = msgspec.msgpack.encode(AckV2(2, 4, 1, [(7, "load is not finite")]))
    got = wire.decode(old)       # an older collector's reply: no high-water mark
    assert got == wire.Ack(2, 4, 1, [(7, "load is not finite")])
    assert (got.max_seq, got.missing, got.conflicts, got.instance) == (-1, [], [], "")
    hello2 = bytes.fromhex("97 a568656c6c6f 02 a461636d65 a26d31 a14c cb4018000000000000"
                           " a178".replace(" ", ""))       # a schema-2 agent's hello
    h = wire.decode(hello2)
    assert h == wire.Hello(2, "acme", "m1", "L", 6.0, "x") and h.acked == []
    h3 = wire.Hello(3, "acme", "m1", "L", 6.0, "x", [(0, 41), (50, 50)])
    assert wire.encode(h3).hex() == ("9aa568656c6c6f03a461636d65a26d31a14ccb4018000000000000"
                                     "a178929200299232 32 90 90".replace(" ", ""))
