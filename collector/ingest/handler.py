"""The ingest thread: decode, validate, commit, then acknowledge.

Zenoh callbacks only enqueue (a slow callback stalls the link: docs/fleet.md); this
thread takes what is queued, at most ``max_batch`` queries or ``linger`` seconds
at a time, writes it all in one transaction and only after COMMIT replies to each
query. A message that cannot be decoded, has an unsupported version, or claims
another machine or customer than its key is recorded in ``rejected`` with the
reason and the sender's key; the service keeps going.

One machine cannot crowd out the others: each key's machine has a token bucket
(collector/ingest/ratelimit.py); a message over it is answered at once, in the
callback, with a Nack starting "busy:" (the agent sends it again later, unchanged;
nothing is quarantined) and counted in rejected_counts, and never reaches the ingest
queue. Presence (liveliness) is coalesced off the queue: the
latest state per machine, written at most every PRESENCE_EVERY seconds.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from collector.ingest.plan import Plan, log_ok, plan_item
from collector.ingest.ratelimit import MAX_SOURCES, RATE_BYTES, RATE_PER_S, RateLimit
from collector.store.cycles import Row
from collector.store.db import Store
from collector.store.rejects import Payload
from shared import seqnum, wire

__all__ = ["Ingestor", "Item"]

log = logging.getLogger("collector.ingest")

#: seconds between writes of the coalesced presence
PRESENCE_EVERY = 0.5
#: the reason recorded for a message on a key expression (refused in the callback)
WILDCARD = "refused: a key expression with a wildcard names no machine"
_MAX_RANGES = 10_000     # acknowledged ranges of a hello the collector looks at

#: a queued item: ("query", a Zenoh query), ("presence", (key, kind)), ("busy", (key,
#: why)),
#: ("admin", a Zenoh query: collector/ingest/admin.py)
Item = tuple[str, Any]
#: a rejection to record: key, reason, payload (or a function making it)
Reject = tuple[str, str, Payload]
#: the reply due to a query: a message, or a batch's rows [a, b) and its bad summaries
Reply = wire.Message | tuple[int, int, list[tuple[int, str]]]


def _span(seqs: list[int]) -> str:
    """A few numbers for a log line: '3', '3, 7' or '3 .. 90'."""
    return ", ".join(map(str, seqs)) if len(seqs) <= 2 else f"{min(seqs)} .. {max(seqs)}"


def _source(key: str) -> str | None:
    """customer/machine of fleet/<customer>/<machine>/<leaf>, or None."""
    parts = key.split("/")
    return f"{parts[1]}/{parts[2]}" if len(parts) == 4 and parts[0] == wire.keys.ROOT \
        else None


@dataclass
class _Txn:
    """What one ingest transaction writes, and the replies due after its COMMIT."""

    replies: list[tuple[Any, Reply]] = field(default_factory=list)
    rows: list[Row] = field(default_factory=list)
    ops: list[tuple[str, str, wire.OperatingHour]] = field(default_factory=list)
    #: replayed logs' start times, by (machine, log key)
    logs: dict[tuple[str, str], float] = field(default_factory=dict)
    rejects: list[Reject] = field(default_factory=list)
    #: the rejects that are whole messages (logged one by one)
    messages: list[int] = field(default_factory=list)
    #: machines registered in this transaction, with their customer
    owners: dict[str, str] = field(default_factory=dict)


class Ingestor(threading.Thread):
    def __init__(self, store: Store, max_batch: int = 256, linger: float = 0.005,
                 checkpoint_every: float = 60.0) -> None:
        super().__init__(name="ingest", daemon=True)
        self.store = store
        self.q: queue.Queue[Item] = queue.Queue(maxsize=100_000)
        self.max_batch, self.linger = max_batch, linger
        self._stop_evt = threading.Event()
        self.stats = {"batches": 0, "stored": 0, "duplicates": 0, "rejected": 0,
                      "conflicts": 0}
        self._rej_minute, self._rej_unlogged = -1, 0
        self.checkpoint_every = checkpoint_every
        self._checkpointed = time.monotonic()
        self.limit = RateLimit()
        self._busy: list[tuple[str, str]] = []  # messages put off (key, why), to count
        self._presence: dict[str, str] = {}     # key -> latest kind, to write
        self._side = threading.Lock()
        self._presence_at = 0.0

    # called from Zenoh's threads: enqueue (or put off) only
    def on_query(self, query: Any) -> None:
        key = str(query.key_expr)
        if not wire.keys.concrete(key):
            # before the rate limit and the queue: a key expression names no machine,
            # so no bucket would hold it back (fleet/acme/m/**/ingest)
            self._put_off(key, WILDCARD)
            try:
                query.reply_err(wire.encode(wire.Nack(
                    wire.SCHEMA_VERSION, f"{WILDCARD}: send on the machine's own key")))
            finally:
                query.drop()
            return
        source = _source(key)
        if source is not None:
            size = len(query.payload) if query.payload is not None else 0
            if not self.limit.take(source, 1.0 + size // RATE_BYTES):
                self._put_off(key, f"{wire.BUSY} over the rate limit")
                _reply(query, wire.Nack(wire.SCHEMA_VERSION,
                                        f"{wire.BUSY} {source} is over {RATE_PER_S:g} "
                                        "messages a second; send it again later"))
                return
        try:
            self.q.put_nowait(("query", query))
        except queue.Full:
            log.warning("ingest queue full: dropping a query (the agent will resend)")
            query.drop()

    def _put_off(self, key: str, reason: str) -> None:
        """Count a message answered in the callback (at most MAX_SOURCES between two
        writes: a flood costs no memory)."""
        with self._side:
            if len(self._busy) < MAX_SOURCES:
                self._busy.append((key, reason))

    def on_presence(self, sample: Any) -> None:
        key, kind = str(sample.key_expr), str(sample.kind)
        with self._side:
            if key in self._presence or len(self._presence) < MAX_SOURCES:
                self._presence[key] = kind

    def _side_items(self, force: bool = False) -> list[Item]:
        """The coalesced presence (at most every PRESENCE_EVERY s) and the messages put
        off since the last call, as queue items."""
        now = time.monotonic()
        with self._side:
            busy, self._busy = self._busy, []
            pres: dict[str, str] = {}
            if self._presence and (force or now - self._presence_at >= PRESENCE_EVERY):
                pres, self._presence, self._presence_at = self._presence, {}, now
        return [("presence", kv) for kv in pres.items()] + [("busy", k) for k in busy]

    def stop(self) -> None:
        """Finish what is queued, then end."""
        self._stop_evt.set()

    def run(self) -> None:
        while True:
            self._maybe_checkpoint()
            try:
                items: list[Item] = [self.q.get(timeout=0.1)]
            except queue.Empty:
                items = self._side_items(force=self._stop_evt.is_set())
                if not items:
                    if self._stop_evt.is_set():
                        return
                    continue
            deadline = time.monotonic() + self.linger
            while len(items) < self.max_batch:
                try:
                    items.append(self.q.get(timeout=max(deadline - time.monotonic(), 0)))
                except queue.Empty:
                    break
            if items[0][0] == "query" or len(items) > 1:
                items += self._side_items()
            try:
                self._process(items)
            except Exception:
                log.exception("ingest batch failed; its queries get no reply and are resent")
                for kind, item in items:
                    if kind == "query":
                        item.drop()

    def _maybe_checkpoint(self) -> None:
        """Bound what lives only in DuckDB's WAL (a WAL cut short is dropped silently at
        the next start): write it into the database file every ``checkpoint_every`` s."""
        if time.monotonic() - self._checkpointed < self.checkpoint_every:
            return
        self._checkpointed = time.monotonic()
        try:
            self.store.checkpoint()
        except Exception:
            log.exception("checkpoint failed; the WAL keeps the data")

    def _process(self, items: list[Item]) -> None:
        """Validate every message and summary on its own, then write what passed in one
        transaction and reply after COMMIT. Should the transaction still fail, each
        message is written in a transaction of its own, so one bad message costs only
        its own reply (a Nack, recorded in ``rejected``), never the others'."""
        now = time.time()
        plans = [plan_item(kind, item, now) for kind, item in items]
        try:
            self._commit(plans, now)
        except Exception:
            log.exception("ingest transaction of %d messages failed; writing each alone",
                          len(plans))
            for plan in plans:
                try:
                    self._commit([plan], now)
                except Exception as e:
                    self._fail(plan, e, now)

    def _commit(self, plans: list[Plan], now: float) -> None:
        st = self.store
        txn = _Txn()
        st.begin()
        try:
            for plan in plans:
                self._stage(plan, txn, now)
            status = st.insert_cycles(txn.rows, now)
            st.upsert_operating(txn.ops, now)
            st.register_logs(txn.logs, now)
            kept = st.reject_many(txn.rejects, now)
            st.commit()
        except Exception:
            st.rollback()
            raise
        self.stats["rejected"] += len(txn.rejects)
        self._log_rejections(txn.rejects, txn.messages, kept, now)
        self._acknowledge(txn, status)     # only now, after COMMIT
        new = status.count("new")
        self.stats["batches"] += 1
        self.stats["stored"] += new
        self.stats["duplicates"] += status.count("duplicate")
        if txn.rows:
            log.debug("committed %d new cycles (%d duplicates)", new, len(txn.rows) - new)

    def _stage(self, plan: Plan, txn: _Txn, now: float) -> None:
        """Write (within the transaction) or set aside what one plan holds."""
        st = self.store
        if plan.kind == "skip":
            return
        if plan.kind == "busy":
            txn.rejects.append((plan.key, plan.reason or wire.BUSY, b""))
            return
        if plan.kind == "presence":
            st.presence(plan.customer, plan.machine, plan.online, now)
            log.info("machine %s/%s %s", plan.customer, plan.machine,
                     "online" if plan.online else "offline")
            return
        msg, reason = plan.msg, plan.reason
        if msg is not None and reason is None:
            owner = txn.owners.get(msg.machine) or st.machine_owner(msg.machine)
            if owner is not None and owner != msg.customer:
                reason = f"machine {msg.machine} belongs to customer {owner}, " \
                         f"not {msg.customer}"
        if msg is None or reason is not None:
            reason = reason or "no message"
            txn.messages.append(len(txn.rejects))
            txn.rejects.append((plan.key, reason, plan.payload))
            txn.replies.append((plan.query, wire.Nack(wire.SCHEMA_VERSION, reason)))
        elif isinstance(msg, wire.Hello):
            self._stage_hello(plan.query, msg, txn, now)
        else:
            self._stage_batch(plan, msg, txn, now)

    def _stage_hello(self, query: Any, msg: wire.Hello, txn: _Txn, now: float) -> None:
        st = self.store
        st.upsert_machine(msg, now)
        txn.owners.setdefault(msg.machine, msg.customer)
        acked = [(a, b) for a, b in msg.acked[:_MAX_RANGES] if a <= b]
        claims = {(msg.machine, k): t for k, t in msg.claim if log_ok(k, t, now)}
        st.register_logs(claims, now)          # now, so a hello after it sees them
        txn.replies.append((query, wire.Ack(
            wire.SCHEMA_VERSION, 0, 0, max_seq=st.machine_seq(msg.machine),
            missing=st.missing(msg.machine, acked), instance=st.instance,
            logs=st.replayed_logs(msg.machine, list(msg.ask)))))

    def _stage_batch(self, plan: Plan, msg: wire.IngestBatch, txn: _Txn, now: float) -> None:
        self._refuse_far_numbers(plan, msg.machine, now)
        for c, why in plan.bad:
            txn.rejects.append((plan.key, f"seq {c.seq}: {why}", _one(msg, [c], [])))
        for h, why in plan.bad_ops:
            txn.rejects.append((plan.key, f"operating hour {h.hour}: {why}",
                                _one(msg, [], [h])))
        first = len(txn.rows)
        txn.rows += [(msg.customer, msg.machine, c) for c in plan.good]
        txn.ops += [(msg.customer, msg.machine, h) for h in plan.ops]
        for key, start in plan.logs:
            txn.logs.setdefault((msg.machine, key), start)
        txn.replies.append((plan.query, (first, len(txn.rows),
                                         [(c.seq, why) for c, why in plan.bad])))

    def _refuse_far_numbers(self, plan: Plan, machine: str, now: float) -> None:
        """Move the summaries numbered more than SEQ_JUMP past the machine's highest
        number (as committed: a batch cannot build on one of the same transaction) from
        ``plan.good`` to ``plan.bad``. The database is asked only when a number lies
        past the ceiling of a machine with no number yet, which honest batches never do."""
        if not plan.good or max(c.seq for c in plan.good) <= seqnum.seq_ceiling(-1, now):
            return
        ceiling = seqnum.seq_ceiling(self.store.machine_seq(machine), now)
        far = [c for c in plan.good if c.seq > ceiling]
        if far:
            plan.good = [c for c in plan.good if c.seq <= ceiling]
            plan.bad += [(c, f"seq {c.seq} past {ceiling}, {seqnum.PAST_CEILING} "
                             f"({seqnum.SEQ_JUMP} past its highest number)")
                         for c in far]

    def _acknowledge(self, txn: _Txn, status: list[str]) -> None:
        """Reply to every query of a committed transaction."""
        for query, r in txn.replies:
            if isinstance(r, tuple):
                a, b, bad = r
                mine_st = status[a:b]
                conflicts = [txn.rows[a + k][2].seq for k, x in enumerate(mine_st)
                             if x == "conflict"]
                if conflicts:
                    log.error("machine %s sent %d summaries whose numbers hold other cycles "
                              "here (seq %s): kept in the quarantine table", txn.rows[a][1],
                              len(conflicts), _span(conflicts))
                r = wire.Ack(wire.SCHEMA_VERSION, mine_st.count("new"),
                             mine_st.count("duplicate"), bad, conflicts=conflicts,
                             instance=self.store.instance)
                self.stats["conflicts"] += len(conflicts)
            _reply(query, r)

    def _fail(self, plan: Plan, e: Exception, now: float) -> None:
        """A message that could not be written even alone: recorded, answered with a
        Nack (an item that is no query is dropped)."""
        if plan.query is None:
            log.error("could not record %s: %s", plan.kind, e)
            return
        reason = f"internal error: {type(e).__name__}"
        try:
            self.store.rollback()
        except Exception:
            pass
        try:
            self.store.begin()
            self.store.reject_many([(plan.key, reason, plan.payload)], now)
            self.store.commit()
        except Exception:
            log.exception("could not record a rejection")
            try:
                self.store.rollback()
            except Exception:
                pass
        self.stats["rejected"] += 1
        _reply(plan.query, wire.Nack(wire.SCHEMA_VERSION, reason))

    def _log_rejections(self, rejects: list[Reject], messages: list[int], kept: list[bool],
                        now: float) -> None:
        """A warning for each rejected message recorded in ``rejected``; the rest only
        counted, in one line a minute."""
        for i in messages:
            if kept[i]:
                log.warning("rejected a message on %s: %s", rejects[i][0], rejects[i][1])
        minute = int(now // 60)
        if minute != self._rej_minute:
            if self._rej_unlogged:
                log.warning("%d more rejections in the previous minute counted in the "
                            "rejected_counts table, not recorded one by one",
                            self._rej_unlogged)
            self._rej_minute, self._rej_unlogged = minute, 0
        self._rej_unlogged += sum(1 for k in kept if not k)


def _one(msg: wire.IngestBatch, cycles: list[wire.CycleSummary],
         hours: list[wire.OperatingHour]) -> Callable[[], bytes]:
    """The payload recorded for one rejected summary or hour, made only if it is kept."""
    return lambda: wire.encode(wire.IngestBatch(msg.v, msg.customer, msg.machine, cycles,
                                                hours))


def _reply(query: Any, msg: wire.Message) -> None:
    try:
        query.reply(query.key_expr, wire.encode(msg))
    except Exception as e:   # the requester may have gone: it will resend
        log.debug("reply failed: %s", e)
    finally:
        query.drop()
