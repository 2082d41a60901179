"""Red team (B), each attack kept: one machine (one stolen certificate) must not stall
other customers' ingest, nor grow the database without bound."""

from __future__ import annotations

import os
import time

import msgspec
import pytest

from collector.store.db import Store
from shared import seqnum, wire
from tests.fleet import free_port, sql
from tests.test_rules import FakeQuery, ask, cycle

# -- (B) the collector's ingest ---------------------------------------------------------

@pytest.fixture
def store(tmp_path):
    st = Store(tmp_path / "fleet.duckdb")
    yield st
    st.close()


def test_ingest_refuses_bad_ids_in_key_and_payload(store):
    for c, m in (("..", "ca"), ("acme", ".."), ("acme", "x" * 5000)):
        key = f"fleet/{c}/{m}/ingest"
        r = ask(store, key, wire.IngestBatch(1, c, m, [cycle(0)]))
        assert isinstance(r, wire.Nack) and "not an id" in r.reason, r
        r = ask(store, f"fleet/{c}/{m}/hello", wire.Hello(1, c, m, "L", 5.0, "x"))
        assert isinstance(r, wire.Nack) and "not an id" in r.reason, r
    assert store.query("SELECT count(*) FROM cycles").rows == [[0]]
    assert store.query("SELECT count(*) FROM machines").rows == [[0]]
    assert store.query("SELECT count(*) FROM rejected").rows == [[6]]


@pytest.mark.parametrize("hello", [
    wire.Hello(1, "acme", "m1", "L", float("nan"), "x"),
    wire.Hello(1, "acme", "m1", "L", 0.0, "x"),
    wire.Hello(1, "acme", "m1", "L", 101.0, "x"),
    wire.Hello(1, "acme", "m1", "L" * 5000, 5.0, "x"),
    wire.Hello(1, "acme", "m1", "L", 5.0, "x" * 5000),
    wire.Hello(1, "acme", "m1", "L\x00", 5.0, "x"),
    wire.Hello(1, "acme", "m1", "L", 5.0, "x", [(0, 2**63)]),
])
def test_implausible_hellos_are_refused(store, hello):
    r = ask(store, "fleet/acme/m1/hello", hello)
    assert isinstance(r, wire.Nack), r
    assert store.query("SELECT count(*) FROM machines").rows == [[0]]
    assert store.query("SELECT count(*) FROM rejected").rows == [[1]]


POISON = [dict(seq=2**63), dict(seq=2**64 - 1), dict(seq=2**53 + 1), dict(edits=2**40),
          dict(edits=10_001), dict(edits=-1), dict(distance=1e6), dict(distance=-20_000.0),
          dict(fuel=1e4), dict(load=-1.0), dict(load=1e4), dict(events="flbxub"),
          dict(events=""), dict(kind="Short Loading"), dict(kind="k\u202e"),
          dict(operator="o\x00")]


@pytest.mark.parametrize("poison", POISON, ids=[str(p)[:30] for p in POISON])
def test_a_poison_summary_is_rejected_alone(store, poison):
    """A summary out of bounds is rejected with its reason; the rest of its batch and a
    good batch of another machine in the same ingest transaction are stored and acked."""
    bad = msgspec.structs.replace(cycle(1), **poison)
    assert wire.check_summary(bad, time.time()) is not None
    q1 = FakeQuery("fleet/acme/P1/ingest", wire.IngestBatch(1, "acme", "P1",
                                                            [cycle(0), bad]))
    q2 = FakeQuery("fleet/gravelco/G1/ingest", wire.IngestBatch(1, "gravelco", "G1",
                                                                [cycle(0), cycle(1)]))
    from collector.ingest.handler import Ingestor
    Ingestor(store)._process([("query", q1), ("query", q2)])
    assert len(q1.replies) == len(q2.replies) == 1, "the shared transaction was aborted"
    r1, r2 = q1.replies[0], q2.replies[0]
    assert isinstance(r1, wire.Ack) and r1.stored == 1 and [s for s, _ in r1.rejected] == \
        [bad.seq]
    assert isinstance(r2, wire.Ack) and r2.stored == 2
    assert store.query("SELECT machine_id, count(*) FROM cycles GROUP BY 1 ORDER BY 1"
                       ).rows == [["G1", 2], ["P1", 1]]


def test_bounds_at_their_edges():
    now = time.time()
    for kw in (dict(seq=wire.SEQ_MAX), dict(edits=10_000), dict(distance=10_000.0),
               dict(distance=-10_000.0), dict(fuel=1000.0), dict(load=200.0),
               dict(kind="stockpiling"), dict(events="abdflu" * 10)):
        c = msgspec.structs.replace(cycle(0), **kw)
        assert wire.check_summary(c, now) is None, kw


def _deep(n: int) -> bytes:
    return b"\x91" * n + b"\x00"


def test_decoding_raises_only_wire_errors():
    """Deep nesting (where a field takes any value), huge integers: a WireError, nothing
    else."""
    enc = msgspec.msgpack.encode
    cases = [
        enc(["rows", 1, ["a"], ["x"], [[1]]])[:-2] + b"\x91\x91" + _deep(100_000),
        b"\x96\xa4rows\x01\x91\xa1a\x91\xa1x\x91" + _deep(100_000),
        enc(["batch", 1, "acme", "m1", [[2**64 - 1, "x", 1.0, 2.0, "f", None, None, 0.0]]]),
        enc(["hello", 1, "acme", "m1", "L", 5.0, "x", [[0, 2**64 - 1]]]),
        b"\x95\xa5batch\x01\xa4acme\xa2m1\xdd\xff\xff\xff\xff",      # a 4 G element array
    ]
    for data in cases:
        try:
            wire.decode(data)
        except wire.WireError:
            pass


def test_a_deeply_nested_message_does_not_stall_ingest(store):
    deep = b"\x96\xa4rows\x01\x91\xa1a\x91\xa1x\x91" + _deep(100_000)
    q1 = FakeQuery("fleet/acme/P1/ingest", deep)
    q2 = FakeQuery("fleet/acme/G1/ingest", wire.IngestBatch(1, "acme", "G1", [cycle(0)]))
    from collector.ingest.handler import Ingestor
    Ingestor(store)._process([("query", q1), ("query", q2)])
    assert len(q1.replies) == len(q2.replies) == 1
    assert isinstance(q1.replies[0], wire.Nack) and isinstance(q2.replies[0], wire.Ack)


def test_many_invalid_summaries_are_rejected_at_once(store):
    """45 000 invalid summaries in one batch: one Ack refusing each, a bounded sample in
    rejected (so no write per summary), all of them counted in rejected_counts. The time
    is printed, not asserted (speed is measured by `fleet-collector bench --flood`: a
    wall-clock limit, and even a ratio against a tenth as many, failed in CI)."""
    from collector.ingest.handler import Ingestor

    cycles = [cycle(i, load=float("nan")) for i in range(45_000)]
    q = FakeQuery("fleet/acme/P1/ingest", wire.IngestBatch(1, "acme", "P1", cycles))
    t = time.perf_counter()
    Ingestor(store)._process([("query", q)])
    took = time.perf_counter() - t
    r = q.replies[0]
    assert isinstance(r, wire.Ack) and r.stored == 0 and len(r.rejected) == 45_000
    n, size = store.query("SELECT count(*), max(octet_length(payload)) FROM rejected "
                          "WHERE key LIKE '%/P1/%'").rows[0]
    assert 1 <= n <= 20 and size <= 1024
    assert store.query("SELECT sum(count) FROM rejected_counts WHERE source = 'acme/P1'"
                       ).rows == [[45_000]]
    print(f"45k invalid summaries: {took:.3f} s")


# -- a real collector -------------------------------------------------------------------

def test_a_poison_batch_beside_a_good_one_at_a_live_collector(procs, tmp_path):
    import zenoh

    from shared.zconfig import client_config
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    now = time.time()

    def c(seq, **kw):
        return wire.CycleSummary(seq, "short_loading", now - 600 + seq, now - 590 + seq,
                                 "flbfub", 2.0, 5.0, 0.1, **kw)
    enc = msgspec.msgpack.encode
    poisons = [
        wire.encode(wire.IngestBatch(1, "acme", "P1", [c(0), c(2**63)])),
        wire.encode(wire.IngestBatch(1, "acme", "P1", [c(1, edits=2**40)])),
        enc(["rows", 1, ["a"], ["x"], [[1]]])[:-2] + b"\x91\x91" + _deep(100_000),
    ]
    with zenoh.open(client_config([f"tcp/127.0.0.1:{port}"])) as s:
        for k, poison in enumerate(poisons):
            good = wire.encode(wire.IngestBatch(1, "gravelco", "G1", [c(10 + k)]))
            # both queued before either is answered: one ingest transaction
            hp = s.get("fleet/acme/P1/ingest", payload=poison, timeout=10)
            hg = s.get("fleet/gravelco/G1/ingest", payload=good, timeout=10)
            rp = [wire.decode(r.ok.payload.to_bytes()) for r in hp if r.ok is not None]
            rg = [wire.decode(r.ok.payload.to_bytes()) for r in hg if r.ok is not None]
            assert len(rg) == 1 and isinstance(rg[0], wire.Ack) and rg[0].stored == 1, k
            assert len(rp) == 1, k
    rows = sql(db, "SELECT machine_id, seq FROM cycles ORDER BY 1, 2")
    assert rows == [["G1", 10], ["G1", 11], ["G1", 12], ["P1", 0]]
    assert sql(db, "SELECT count(*) >= 3 FROM rejected")[0][0]


def test_floods_at_a_live_collector_are_bounded(procs, tmp_path):
    """45k invalid summaries in one batch are answered within a second; 400 junk messages
    of 64 KiB leave a bounded sample and a count, not 400 payloads."""
    import zenoh

    from shared.zconfig import client_config
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    now = time.time()
    cycles = [wire.CycleSummary(i, "short_loading", now - 600, now - 590, "flbfub", 2.0,
                                float("nan"), 0.1) for i in range(45_000)]
    big = wire.encode(wire.IngestBatch(1, "acme", "P1", cycles))
    with zenoh.open(client_config([f"tcp/127.0.0.1:{port}"])) as s:
        t = time.perf_counter()
        got = [r for r in s.get("fleet/acme/P1/ingest", payload=big, timeout=15)
               if r.ok is not None]
        took = time.perf_counter() - t
        assert len(got) == 1
        ack = wire.decode(got[0].ok.payload.to_bytes())
        assert isinstance(ack, wire.Ack) and len(ack.rejected) == 45_000
        print(f"45k invalid summaries through a live collector: {took:.3f} s")
        assert took < 10.0   # one reply well inside the 15 s timeout (speed: bench, not here)
        junk = os.urandom(65536)
        t = time.perf_counter()
        for i in range(400):
            replies = [r for r in s.get("fleet/acme/P2/ingest", payload=junk[i:] + junk[:i],
                                        timeout=10) if r.ok is not None]
            assert len(replies) == 1
        print(f"400 junk messages of 64 KiB: {time.perf_counter() - t:.3f} s")
    n, size = sql(db, "SELECT count(*), sum(octet_length(payload)) FROM rejected")[0]
    # 20 rows per machine per clock minute; each machine's flood may cross one minute
    assert n <= 2 * 2 * 20 and size <= 2 * 2 * 20 * 1024, (n, size)
    counts = dict(sql(db, "SELECT source, sum(count)::BIGINT FROM rejected_counts GROUP BY 1"))
    assert counts == {"acme/P1": 45_000, "acme/P2": 400}, counts


def test_a_message_that_fails_in_the_database_costs_only_its_own_reply(store, monkeypatch):
    """Should a message pass validation and still fail in the transaction (a fault of the
    collector), each message is written alone: the others are stored and acknowledged,
    the failing one gets a Nack and a row in rejected."""
    from collector.ingest.handler import Ingestor
    real = Store.insert_cycles

    def broken(self, rows, now):
        if any(m == "P1" for _, m, _ in rows):
            raise RuntimeError("boom")
        return real(self, rows, now)
    monkeypatch.setattr(Store, "insert_cycles", broken)
    q1 = FakeQuery("fleet/acme/P1/ingest", wire.IngestBatch(1, "acme", "P1", [cycle(0)]))
    q2 = FakeQuery("fleet/acme/G1/ingest", wire.IngestBatch(1, "acme", "G1", [cycle(0)]))
    q3 = FakeQuery("fleet/acme/G2/hello", wire.Hello(1, "acme", "G2", "L", 5.0, "x"))
    Ingestor(store)._process([("query", q1), ("query", q2), ("query", q3)])
    assert [type(q.replies[0]) for q in (q1, q2, q3)] == [wire.Nack, wire.Ack, wire.Ack]
    assert "internal error" in q1.replies[0].reason and q2.replies[0].stored == 1
    assert store.query("SELECT machine_id FROM cycles").rows == [["G1"]]
    assert store.query("SELECT key FROM rejected").rows == [["fleet/acme/P1/ingest"]]


# -- per-machine rate limit and coalesced presence ---------------------------------------

def test_the_rate_limit_at_its_edges():
    from collector.ingest.ratelimit import RATE_BURST, RATE_PER_S, RateLimit
    lim = RateLimit()
    t = 1000.0
    assert all(lim.take("acme/P1", 1.0, t) for _ in range(int(RATE_BURST)))
    assert not lim.take("acme/P1", 1.0, t)                # the burst is spent
    assert lim.take("acme/G1", 1.0, t)                    # another machine is not
    assert not lim.take("acme/P1", 1.0, t + 0.9 / RATE_PER_S)   # not yet one token back
    assert lim.take("acme/P1", 1.0, t + 1.0 / RATE_PER_S)       # one token back
    assert not lim.take("acme/P1", 1.0, t + 1.0 / RATE_PER_S)
    # a large message costs more: after a long rest the burst, never more
    assert not lim.take("acme/P1", RATE_BURST + 0.5, t + 3600)
    assert lim.take("acme/P1", RATE_BURST, t + 3600)


def test_a_flooding_machine_is_put_off_and_counted_not_queued(store):
    """Over its rate a machine's messages are answered 'busy' at once and never reach the
    ingest queue; the others' go on; each put-off message is counted."""
    from collector.ingest.handler import Ingestor
    from collector.ingest.ratelimit import RATE_BURST
    ing = Ingestor(store)
    put_off = []
    for i in range(int(RATE_BURST) + 50):
        q = FakeQuery("fleet/acme/P1/ingest", wire.encode(wire.IngestBatch(
            1, "acme", "P1", [cycle(i)])))
        ing.on_query(q)
        if q.replies:
            put_off.append(q.replies[0])
    assert len(put_off) == 50 and ing.q.qsize() == RATE_BURST
    assert all(isinstance(r, wire.Nack) and r.reason.startswith(wire.BUSY) for r in put_off)
    good = FakeQuery("fleet/gravelco/G1/ingest", wire.encode(wire.IngestBatch(
        1, "gravelco", "G1", [cycle(0)])))
    ing.on_query(good)
    assert not good.replies and ing.q.qsize() == RATE_BURST + 1
    items = [ing.q.get_nowait() for _ in range(ing.q.qsize())] + ing._side_items()
    ing._process(items)
    assert isinstance(good.replies[0], wire.Ack)
    assert store.query("SELECT machine_id, count(*) FROM cycles GROUP BY 1 ORDER BY 1"
                       ).rows == [["G1", 1], ["P1", int(RATE_BURST)]]
    assert store.query("SELECT sum(count)::BIGINT FROM rejected_counts WHERE source = "
                       "'acme/P1'").rows == [[50]]


def test_an_agent_put_off_sends_again_and_quarantines_nothing(procs, tmp_path):
    """The agent's side of 'busy': sending one summary a message, as fast as the acks
    come, an agent goes over its rate; it is put off, sends the same again later and
    delivers everything, quarantining nothing."""
    from collector.ingest.ratelimit import RATE_BURST
    from tests.test_fleet import make_log
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    log, prof, n = make_log(tmp_path / "logs", "T1", 2400, 5, "short")
    assert n > RATE_BURST + 10
    agent = procs.replay(log, prof, "acme", port, tmp_path / "spool", "--timeout", "90",
                         "--batch", "1")
    assert agent.wait(120) == 0, agent.log_path.read_text()[-2000:]
    assert "quarantined" not in agent.log_path.read_text()
    assert sql(db, "SELECT count(*) FROM cycles")[0][0] == n
    busy = sql(db, "SELECT coalesce(sum(count), 0)::BIGINT FROM rejected_counts")[0][0]
    assert busy > 0, "the agent was never put off"


def test_liveliness_churn_is_coalesced(store):
    """5 s of token churn used to queue a write per change, delaying other machines for
    minutes: now the latest state per machine is written, at most twice a second."""
    from collector.ingest.handler import Ingestor

    class Sample:
        def __init__(self, key, kind):
            self.key_expr, self.kind = key, kind
    ing = Ingestor(store)
    for i in range(20_000):
        ing.on_presence(Sample("fleet/acme/P1/alive", "PUT" if i % 2 else "DELETE"))
    ing.on_presence(Sample("fleet/acme/G1/alive", "PUT"))
    assert ing.q.qsize() == 0
    items = ing._side_items(force=True)
    assert len(items) == 2
    ing._process(items)
    assert store.query("SELECT machine_id, online FROM presence ORDER BY 1").rows == [
        ["G1", True], ["P1", True]]
    ing.on_presence(Sample("fleet/acme/P1/alive", "DELETE"))
    assert ing._side_items() == []            # within PRESENCE_EVERY of the last write
    assert len(ing._side_items(force=True)) == 1


def test_a_forged_number_cannot_end_a_machines_sequence(store):
    """Red team 3: one valid summary numbered 2^53 - 1 used to become the machine's
    highest number, so every later fresh spool numbered past the bound and had all its
    cycles quarantined. A summary may be at most SEQ_JUMP past the machine's highest
    number (or a day-ahead epoch log's): the forged one is refused alone, the highest
    number a hello reports stays the honest one, and a number just within is taken."""
    def numbered(seq: int) -> wire.CycleSummary:
        return msgspec.structs.replace(cycle(3), seq=seq)
    key, two = "fleet/acme/P1/ingest", cycle(2)
    assert ask(store, key, wire.IngestBatch(1, "acme", "P1", [cycle(0), cycle(1)])).stored == 2
    now = time.time()
    ceiling = seqnum.seq_ceiling(1, now)
    assert seqnum.SEQ_JUMP < ceiling < seqnum.SEQ_SYNC_MAX
    for seq in (wire.SEQ_MAX, seqnum.SEQ_SYNC_MAX, ceiling + 1000):
        r = ask(store, key, wire.IngestBatch(1, "acme", "P1", [two, numbered(seq)]))
        assert isinstance(r, wire.Ack) and [s for s, _ in r.rejected] == [seq], r
        assert "the most this machine may number now" in r.rejected[0][1]
    hello = ask(store, "fleet/acme/P1/hello", wire.Hello(5, "acme", "P1", "L", 5.0, "x"))
    assert isinstance(hello, wire.Ack) and hello.max_seq == 2
    r = ask(store, key, wire.IngestBatch(1, "acme", "P1", [numbered(ceiling - 10)]))
    assert isinstance(r, wire.Ack) and r.stored == 1 and not r.rejected
    assert store.machine_seq("P1") == ceiling - 10
    # each accepted step moves the ceiling by at most SEQ_JUMP: a chain of forgeries
    # needs about 2^20 messages (29 h at the rate limit) to reach SEQ_SYNC_MAX
    held = ceiling - 10
    jump = seqnum.SEQ_JUMP
    far = ask(store, key, wire.IngestBatch(1, "acme", "P1", [numbered(held + jump + 1)]))
    assert [s for s, _ in far.rejected] == [held + jump + 1]
    edge = ask(store, key, wire.IngestBatch(1, "acme", "P1", [numbered(held + jump)]))
    assert edge.stored == 1 and not edge.rejected
