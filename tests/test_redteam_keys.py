"""Red team (third round): every key a face acts on is concrete. A key expression
(``*``, ``**``, ``$*``) that the access control lets through, because it lies inside a
customer's or a machine's allowed keys, is refused before any tenant, machine or
rate-limit decision (docs/wire.md, Key space)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import pytest

from collector.ingest.handler import WILDCARD, Ingestor
from collector.ingest.sqlface import SqlFace
from collector.store.db import Store
from shared import wire
from tests.fleet import free_port
from tests.test_security import ask_collector, pki

KEY_EXPRESSIONS = ["fleet/collector/t$*/sql/acme", "fleet/collector/*/sql/acme",
                   "fleet/collector/**", "fleet/acme/T1/**/ingest", "fleet/*/T1/ingest",
                   "fleet/acme/T$*/ingest", "fleet/a$*/T1/cycle"]


class FakeQuery:
    """What a face's callback reads of a Zenoh query, and what it answered."""

    def __init__(self, key: str, payload: bytes = b"") -> None:
        self.key_expr, self._payload = key, payload
        self.parameters: dict[str, str] = {}
        self.replies: list[tuple[str, bytes]] = []
        self.errors: list[bytes] = []
        self.dropped = False

    @property
    def payload(self) -> Any:
        class _P:
            def __init__(self, b: bytes) -> None:
                self.b = b

            def to_bytes(self) -> bytes:
                return self.b

            def __len__(self) -> int:
                return len(self.b)
        return _P(self._payload)

    def reply(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        self.replies.append((str(key), payload))

    def reply_err(self, payload: bytes) -> None:
        self.errors.append(payload)

    def drop(self) -> None:
        self.dropped = True


@pytest.mark.parametrize("key", KEY_EXPRESSIONS)
def test_a_key_expression_is_not_a_key(key):
    assert not wire.keys.concrete(key)
    with pytest.raises(wire.WireError, match="wildcard"):
        wire.keys.parse(key)


def test_concrete_keys():
    for key in ("fleet/acme/T1/ingest", "fleet/collector/fleet-12/sql/acme"):
        assert wire.keys.concrete(key)
    assert wire.keys.parse("fleet/acme/T1/ingest") == ("acme", "T1", "ingest")


def test_the_sql_face_takes_its_tenant_from_a_concrete_key_only(tmp_path):
    store = Store(str(tmp_path / "f.duckdb"))
    try:
        sql_key = "fleet/collector/fleet-12008/sql"
        face = SqlFace(store, sql_key)        # not started: what it queues stays queued
        body = wire.encode(wire.SqlQuery(wire.SCHEMA_VERSION, "SELECT 1"))
        # the old slice by the length of its own key cut 'e' out of this one
        leak = FakeQuery("fleet/collector/fleet-$*/sql/acme", body)
        assert leak.key_expr[len(sql_key) + 1:] == "e"
        for key in (leak.key_expr, f"{sql_key}/*", f"{sql_key}/a$*", "fleet/collector/**"):
            q = leak if key == leak.key_expr else FakeQuery(key, body)
            face.on_query(q)
            assert q.dropped and not q.replies and len(q.errors) == 1, key
            assert "concrete key" in wire.decode(q.errors[0]).error
        assert face.q.empty() and not face._tenants
        # a concrete key names its tenant whole
        q = FakeQuery(f"{sql_key}/e", body)
        face.on_query(q)
        assert face._tenants == {"e"} and face.q.get_nowait()[1] == "e"
        q = FakeQuery("fleet/collector/other-1/sql/acme", body)
        face.on_query(q)
        assert "is not fleet/collector/fleet-12008/sql/<customer>" in \
            wire.decode(q.replies[0][1]).error
    finally:
        store.close()


def test_ingest_refuses_key_expressions_before_the_rate_limit_and_the_queue(tmp_path):
    store = Store(str(tmp_path / "f.duckdb"))
    try:
        ing = Ingestor(store)                  # not started
        batch = wire.encode(wire.IngestBatch(wire.SCHEMA_VERSION, "acme", "T1", []))
        queries = [FakeQuery("fleet/acme/T1/**/ingest", batch) for _ in range(300)]
        for q in queries:
            ing.on_query(q)
        assert ing.q.empty()                   # nothing queued behind honest machines
        assert not ing.limit._b                # no bucket charged or chosen
        assert all(q.dropped and len(q.errors) == 1 and not q.replies for q in queries)
        assert "send on the machine's own key" in wire.decode(queries[0].errors[0]).reason
        # counted (bounded) when the ingest thread next writes
        items = ing._side_items(force=True)
        assert 0 < len(items) <= 300 and items[0] == ("busy", ("fleet/acme/T1/**/ingest",
                                                               WILDCARD))
        ing._process(items)
        n = store.con.execute("SELECT sum(count) FROM rejected_counts").fetchone()[0]
        assert n == len(items)
        # a concrete key still goes through the rate limit and the queue
        ok = FakeQuery("fleet/acme/T1/ingest", batch)
        ing.on_query(ok)
        assert ing.q.qsize() == 1 and ing.limit._b
    finally:
        store.close()


def test_the_collectors_own_presence_is_no_machine(tmp_path):
    from collector.ingest.plan import plan_item
    assert plan_item("presence", ("fleet/collector/fleet-1/alive", "PUT"), 0.0).kind == "skip"
    assert plan_item("presence", ("fleet/acme/**/alive", "PUT"), 0.0).kind == "skip"
    assert plan_item("presence", ("fleet/acme/T1/alive", "PUT"), 0.0).kind == "presence"


def test_a_wildcard_inside_a_customers_allowed_key_reads_no_other_customer(procs, tmp_path):
    """Live, through TLS and the access control: acme's office certificate may query
    fleet/collector/*/sql/acme; a key expression inside that (the collector's name as
    ``$*``) used to be sliced into customer 'e', whose rows it then read."""
    d = tmp_path / "pki"
    pki("init", "--dir", str(d))
    for c, m in (("acme", "T1"), ("e", "E1")):
        pki("issue", "--dir", str(d), "--customer", c, "--machine", m)
    pki("issue", "--dir", str(d), "--customer", "acme", "--office")
    port, db = free_port(), tmp_path / "fleet.duckdb"
    col = procs.collector(db, port, tls_dir=d)

    def cred(*parts):
        base = d.joinpath(*parts)
        return (str(d / "ca.pem"), str(base) + ".pem", str(base) + ".key")
    now = time.time()
    for c, m, n in (("acme", "T1", 2), ("e", "E1", 5)):
        batch = wire.IngestBatch(1, c, m, [wire.CycleSummary(
            i, "cleaning", now - 600 + 60 * i, now - 570 + 60 * i, "fub", None, None, 0.01)
            for i in range(n)])
        assert len(ask_collector(port, cred("machines", c, m), f"fleet/{c}/{m}/ingest",
                                 batch)) == 1
    sql_key = json.loads(Path(str(db) + ".collector.json").read_text())["sql_key"]
    name = sql_key.split("/")[2]
    q = wire.SqlQuery(wire.SCHEMA_VERSION, "SELECT customer_id, count(*) FROM cycles "
                      "GROUP BY 1")
    office = cred("office", "acme")
    mine = ask_collector(port, office, f"{sql_key}/acme", q)
    assert [wire.decode(x.ok.payload.to_bytes()).rows for x in mine] == [[["acme", 2]]]
    # the name as a prefix and $*, as long as the slice that lands on 'e'
    wild = f"fleet/collector/{name[:len(name) - 5]}$*/sql/acme"
    assert wild[len(sql_key) + 1:] == "e"
    for key in (wild, "fleet/collector/*/sql/acme", f"fleet/collector/{name[:3]}$*/sql/acme"):
        assert ask_collector(port, office, key, q) == [], key
    assert procs.term(col) == 0
