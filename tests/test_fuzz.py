"""The collector's decoding and validation never raise on hostile input (hypothesis)."""

from __future__ import annotations

import math
import time

import msgspec
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from collector.ingest.plan import validate
from shared import wire

GOOD = wire.encode(wire.IngestBatch(1, "acme", "m1", [
    wire.CycleSummary(i, "short_loading", 1765700000.0 + 40 * i, 1765700030.0 + 40 * i,
                      "flbfub", 2.0, 5.0, 0.08) for i in range(3)]))


def _plausible(c: wire.CycleSummary, now: float) -> bool:
    """The bounds check_summary promises for a summary it passes, restated independently."""
    finite = all(math.isfinite(x) for x in (c.start, c.end, c.fuel))
    return (finite and 0 <= c.seq <= wire.SEQ_MAX and 0 <= c.edits <= wire.EDITS_MAX
            and 946684800.0 <= c.start <= c.end <= now + 8 * 86400
            and (c.load is None or 0.0 <= c.load <= wire.LOAD_MAX)
            and (c.distance is None or abs(c.distance) <= wire.DISTANCE_MAX)
            and 0.0 <= c.fuel <= wire.FUEL_MAX and len(c.events) <= wire.EVENTS_MAX)


def _validate(payload: bytes, key: str = "fleet/acme/m1/ingest"):
    """The ingestor's verdict, with what an accepted message must then satisfy: it came
    on its own key, in an accepted version, re-encodes to a message accepted alike; a
    refusal says why in words."""
    msg, reason = validate(key, payload)
    assert (msg is None) != (reason is None)
    if msg is None:
        assert isinstance(reason, str) and reason.strip()
        return msg, reason
    assert isinstance(msg, wire.IngestBatch if key.endswith("/ingest") else wire.Hello)
    assert (msg.customer, msg.machine) == tuple(key.split("/")[1:3])
    assert wire.MIN_VERSION <= msg.v <= wire.MAX_ACCEPTED
    again, why = validate(key, wire.encode(msg))
    assert why is None and again == msg
    if isinstance(msg, wire.IngestBatch):
        now = time.time()
        for c in msg.cycles:
            why = wire.check_summary(c, now)
            if why is None:
                assert _plausible(c, now), c
            else:
                assert why.strip()
    return msg, reason


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=2048))
def test_random_bytes(payload):
    _validate(payload)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(0, len(GOOD) - 1), st.integers(0, 255)), max_size=8),
       st.integers(0, len(GOOD)))
def test_mutated_valid_batches(flips, cut):
    b = bytearray(GOOD)
    for pos, val in flips:
        b[pos] = val
    _validate(bytes(b[:cut] if cut else b))


values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**63 - 1) | st.floats() | st.text(max_size=50)
    | st.binary(max_size=50),
    lambda children: st.lists(children, max_size=6) | st.dictionaries(st.text(max_size=5),
                                                                      children, max_size=4),
    max_leaves=40)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(["batch", "hello", "sql", "ack", "x"]), st.lists(values, max_size=6))
def test_structured_garbage(tag, fields):
    _validate(msgspec.msgpack.encode([tag, *fields]))


def test_replayed_logs_registrations_are_checked():
    """A registration is kept only with a content key and a start its cycles may have
    (2000-01-01 to a day ahead: a start beyond would refuse the log's every replay)."""
    from collector.ingest.plan import log_ok
    now = 1.78e9
    assert log_ok("ab12", 1.7e9, now) and log_ok("k" * 64, now + 86400.0, now)
    for key, start in [("ab12", now + 86401.0), ("ab12", 946684799.0), ("", 1.7e9),
                       ("k" * 65, 1.7e9), ("a\nb", 1.7e9), ("ab12", float("nan")),
                       (3, 1.7e9), ("ab12", "x")]:
        assert not log_ok(key, start, now), (key, start)


def test_deep_nesting_and_huge_payloads():
    deep = b"\x91" * 100000 + b"\x00"              # an array nested 100000 deep
    assert _validate(deep)[1] is not None
    huge = b"\xc6" + (5 << 20).to_bytes(4, "big") + b"\x00" * (5 << 20)
    assert "exceeds" in _validate(huge)[1]


def test_a_live_collector_survives_garbage_and_keeps_its_data(tmp_path):
    """300 random and mutated payloads at a running collector: it keeps serving, and the
    data it had accepted is unchanged."""
    import random

    import zenoh

    from shared.zconfig import client_config
    from tests.fleet import Procs, free_port, sql
    procs = Procs(tmp_path)
    try:
        port, db = free_port(), tmp_path / "fleet.duckdb"
        procs.collector(db, port)
        rng = random.Random(7)
        with zenoh.open(client_config([f"tcp/127.0.0.1:{port}"])) as s:
            def ask(payload):
                return [r for r in s.get("fleet/acme/m1/ingest", payload=payload, timeout=5)
                        if r.ok is not None]
            assert len(ask(GOOD)) == 1
            for i in range(300):
                if i % 2:
                    b = bytearray(GOOD)
                    for _ in range(rng.randint(1, 6)):
                        b[rng.randrange(len(b))] = rng.randrange(256)
                    payload = bytes(b[:rng.randrange(1, len(b) + 1)])
                else:
                    payload = rng.randbytes(rng.randrange(0, 400))
                replies = ask(payload)
                assert len(replies) == 1               # always an answer, never a hang
            assert len(ask(GOOD)) == 1                 # still serving
        rows = sql(db, "SELECT seq, kind, events, load FROM cycles ORDER BY seq")
        ok = [r for r in rows if r[:3] in ([0, "short_loading", "flbfub"],
                                           [1, "short_loading", "flbfub"],
                                           [2, "short_loading", "flbfub"])]
        assert len(ok) == 3 and all(r[3] == 5.0 for r in ok)
    finally:
        procs.cleanup()


_ints = st.integers(-2**64, 2**64)
_floats = st.floats() | st.none()


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.tuples(_ints, st.text(max_size=80), st.floats(), st.floats(), st.text(max_size=80),
                 _floats, _floats, st.floats(), _ints, st.none() | st.text(max_size=80)))
def test_summary_checks_never_raise(fields):
    """Whatever a decoded summary holds, the check answers (a reason or None), and what it
    passes fits the database's columns."""
    c = wire.CycleSummary(*fields)
    now = time.time()
    why = wire.check_summary(c, now)
    if why is None:
        assert 0 <= c.seq < 2**63 and 0 <= c.edits < 2**31 and _plausible(c, now)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(max_size=80), st.floats(), st.text(max_size=80),
       st.lists(st.tuples(_ints, _ints), max_size=4))
def test_hello_checks_never_raise(model, max_load, software, acked):
    h = wire.Hello(3, "acme", "m1", model, max_load, software, acked)
    why = wire.check_hello(h)
    if why is None:   # what a passed hello holds
        assert math.isfinite(max_load) and wire.HELLO_LOAD_MIN <= max_load <= wire.HELLO_LOAD_MAX
        assert len(model) <= wire.MODEL_MAX and len(software) <= wire.SOFTWARE_MAX
        assert all(0 <= a <= wire.SEQ_MAX and 0 <= b <= wire.SEQ_MAX for a, b in acked)
    else:
        assert isinstance(why, str) and why.strip()
