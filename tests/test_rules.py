"""The collector's safety rules, each pinned so that weakening it fails a test: the
machine-owner check, the size limits of the wire schema, the tenant sandbox's locked
configuration, and queries that only read."""

from __future__ import annotations

import time

import pytest

from collector.ingest.handler import Ingestor
from collector.ingest.plan import MAX_PAYLOAD as _MAX_PAYLOAD
from collector.store.db import Store
from shared import wire


class _Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data

    def __len__(self) -> int:
        return len(self.data)


class FakeQuery:
    """What the ingest thread uses of a Zenoh query: key, payload, reply, drop."""

    def __init__(self, key: str, msg: wire.Message | bytes) -> None:
        self.key_expr = key
        self.payload = _Payload(msg if isinstance(msg, bytes) else wire.encode(msg))
        self.replies: list[wire.Message] = []

    def reply(self, key, payload) -> None:
        self.replies.append(wire.decode(payload))

    def drop(self) -> None:
        pass


@pytest.fixture
def store(tmp_path):
    st = Store(tmp_path / "fleet.duckdb")
    yield st
    st.close()


def ask(store: Store, key: str, msg) -> wire.Message:
    """One message through the real ingest code path (validate, commit, reply)."""
    q = FakeQuery(key, msg)
    Ingestor(store)._process([("query", q)])
    assert len(q.replies) == 1
    return q.replies[0]


def cycle(seq: int, **kw) -> wire.CycleSummary:
    now = time.time()
    c = dict(seq=seq, kind="short_loading", start=now - 600 + seq, end=now - 590 + seq,
             events="flbfub", distance=2.0, load=5.0, fuel=0.1)
    c.update(kw)
    return wire.CycleSummary(**c)


def rows(store: Store, sql: str) -> list:
    return store.query(sql, 1000).rows


def test_a_machine_cannot_change_customer(store):
    """Machine M, registered by customer A, sent by customer B on B's own keys: refused,
    nothing stored for B, a rejected row with the reason."""
    hello_a = wire.Hello(wire.SCHEMA_VERSION, "A", "M", "L120H", 6.0, "t")
    assert isinstance(ask(store, "fleet/A/M/hello", hello_a), wire.Ack)
    r = ask(store, "fleet/A/M/ingest", wire.IngestBatch(wire.SCHEMA_VERSION, "A", "M",
                                                        [cycle(0), cycle(1)]))
    assert isinstance(r, wire.Ack) and r.stored == 2
    hello_b = wire.Hello(wire.SCHEMA_VERSION, "B", "M", "L90", 3.0, "evil")
    r = ask(store, "fleet/B/M/hello", hello_b)
    assert isinstance(r, wire.Nack) and r.reason == "machine M belongs to customer A, not B"
    r = ask(store, "fleet/B/M/ingest", wire.IngestBatch(wire.SCHEMA_VERSION, "B", "M",
                                                        [cycle(2), cycle(3)]))
    assert isinstance(r, wire.Nack) and r.reason == "machine M belongs to customer A, not B"
    assert rows(store, "SELECT customer_id, seq FROM cycles ORDER BY seq") == [
        ["A", 0], ["A", 1]]
    assert rows(store, "SELECT customer_id, model, software FROM machines") == [
        ["A", "L120H", "t"]]
    assert rows(store, "SELECT key, reason FROM rejected ORDER BY received_at, key") == [
        ["fleet/B/M/hello", "machine M belongs to customer A, not B"],
        ["fleet/B/M/ingest", "machine M belongs to customer A, not B"]]


def test_text_field_limits(store):
    """events 4096, kind 64, operator 256 characters are accepted; one more is refused
    (recorded in rejected, the rest of the batch stored)."""
    now = time.time()
    inside = [cycle(0, events="f" * 4096), cycle(1, kind="k" * 64),
              cycle(2, operator="o" * 256)]
    outside = [cycle(10, events="f" * 4097), cycle(11, kind="k" * 65),
               cycle(12, operator="o" * 257)]
    for c in inside:
        assert wire.check_summary(c, now) is None
    for c in outside:
        assert wire.check_summary(c, now) == "oversized text field"
    r = ask(store, "fleet/acme/m1/ingest", wire.IngestBatch(wire.SCHEMA_VERSION, "acme",
                                                            "m1", inside + outside))
    assert isinstance(r, wire.Ack) and r.stored == 3
    assert r.rejected == [(10, "oversized text field"), (11, "oversized text field"),
                          (12, "oversized text field")]
    assert rows(store, "SELECT seq, length(events), length(kind), length(operator) "
                       "FROM cycles ORDER BY seq") == [[0, 4096, 13, None], [1, 6, 64, None],
                                                       [2, 6, 13, 256]]
    assert rows(store, "SELECT reason FROM rejected ORDER BY reason") == [
        [f"seq {s}: oversized text field"] for s in (10, 11, 12)]


def _batch_of(size: int) -> bytes:
    """A valid ingest batch whose encoding is exactly ``size`` bytes."""
    n = size // 4000 + 1                    # each cycle encodes to more than 4000 bytes
    cycles = [cycle(i, events="f" * 4000) for i in range(n)]
    enc = wire.encode(wire.IngestBatch(wire.SCHEMA_VERSION, "acme", "m1", cycles))
    short = len(enc) - size                 # events lengths 256..4096: one char one byte
    i = 0
    while short > 0:
        cut = min(short, 4000 - 256)
        cycles[i] = cycle(i, events="f" * (4000 - cut))
        short -= cut
        i += 1
    out = wire.encode(wire.IngestBatch(wire.SCHEMA_VERSION, "acme", "m1", cycles))
    assert len(out) == size
    return out


def test_payload_limit(store):
    """A batch of exactly the 4 MiB limit is stored; one byte more is refused whole."""
    at = _batch_of(_MAX_PAYLOAD)
    n = len(wire.decode(at).cycles)
    r = ask(store, "fleet/acme/m1/ingest", at)
    assert isinstance(r, wire.Ack) and r.stored == n > 900 and r.rejected == []
    over = _batch_of(_MAX_PAYLOAD + 1)
    r = ask(store, "fleet/acme/m2/ingest", over.replace(b"\xa2m1", b"\xa2m2", 1))
    assert isinstance(r, wire.Nack)
    assert r.reason == f"payload of {_MAX_PAYLOAD + 1} bytes exceeds {_MAX_PAYLOAD}"
    assert rows(store, "SELECT key FROM rejected") == [["fleet/acme/m2/ingest"]]
    assert rows(store, "SELECT machine_id, count(*) FROM cycles GROUP BY 1") == [["m1", n]]


def test_the_tenant_sandbox_locks_its_configuration(tenant_db, monkeypatch):
    """Inside the sandbox the configuration is locked: even with the statement check
    switched off (so only the sandbox stands), a configuration change is refused."""
    from collector.access import tenant
    from collector.query import rows as rows_mod
    r = tenant.tenant_query(tenant_db.reader, "acme",
                            "SELECT current_setting('lock_configuration') AS locked, "
                            "current_setting('enable_external_access') AS ext")
    assert r.error is None and r.rows == [[True, False]]
    for q in ("SET memory_limit = '1TB'", "EXPLAIN ANALYZE SET threads = 1"):
        r = tenant.tenant_query(tenant_db.reader, "acme", q)      # refused as a statement
        assert r.error is not None and "only queries" in r.error, r
    monkeypatch.setattr(rows_mod, "check_read_only", lambda con, sql: None)
    monkeypatch.setattr(tenant, "check_read_only", lambda con, sql: None)
    for q in ("SET memory_limit = '1TB'", "SET threads = 1", "RESET threads",
              "SET lock_configuration = false", "SET allowed_directories = ['/']"):
        r = tenant.tenant_query(tenant_db.reader, "acme", q)
        assert r.error is not None and "the configuration has been locked" in r.error, (q, r)
    r = tenant.tenant_query(tenant_db.reader, "acme", "SELECT count(*) FROM cycles")
    assert r.rows == [[3]]


def test_explain_analyze_runs_only_queries(tenant_db):
    """EXPLAIN ANALYZE executes the statement it explains: only a query may follow it
    (through a running collector the SQL face shares the writing process)."""
    for q in ("EXPLAIN ANALYZE DELETE FROM cycles", "/* x */ explain analyse DELETE FROM "
              "cycles", "EXPLAIN ANALYZE (FORMAT json) UPDATE cycles SET seq = seq + 100",
              "EXPLAIN ANALYZE CREATE TABLE x AS SELECT 1", "EXPLAIN ANALYZE SET threads=1"):
        r = tenant_db.query(q)
        assert r.error is not None and "only queries are allowed" in r.error, (q, r)
    assert tenant_db.query("SELECT count(*) FROM cycles").rows == [[3]]
    r = tenant_db.query("EXPLAIN ANALYZE SELECT count(*) FROM cycles")   # runs it: no
    assert r.error is not None and "not EXPLAIN ANALYZE" in r.error, r
    r = tenant_db.query("EXPLAIN SELECT count(*) FROM cycles")           # the plan: yes
    assert r.error is None and r.rows
