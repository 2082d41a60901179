"""The ingest thread: decode, validate, commit, then acknowledge.

Zenoh callbacks only enqueue (a slow callback stalls the link, ZENOH-NOTES); this
thread takes what is queued, at most ``max_batch`` queries or ``linger`` seconds
at a time, writes it all in one transaction and only after COMMIT replies to each
query. A message that cannot be decoded, has an unsupported version, or claims
another machine or customer than its key is recorded in ``rejected`` with the
reason and the sender's key; the service keeps going.

One machine cannot crowd out the others: each key's machine (customer/machine; under
TLS, one certificate) has a token bucket of RATE_BURST messages refilled at RATE_PER_S a
second, a message costing one token plus one per full RATE_BYTES of payload; one over
it is answered at once, in the callback, with a Nack starting "busy:" (the agent sends
it again later, unchanged; nothing is quarantined) and counted in rejected_counts, and
never reaches the ingest queue. Presence (liveliness) is coalesced off the queue: the
latest state per machine, written at most every PRESENCE_EVERY seconds.
"""

from __future__ import annotations

import logging
import queue
import threading
import time

from collector.store import Store
from shared import wire
from shared.ids import id_problem, is_id

__all__ = ["Ingestor"]

log = logging.getLogger("collector.ingest")

_MAX_PAYLOAD = 4 << 20   # bytes
#: per machine: messages a second on average, the burst, and the payload bytes that
#: cost one more message (an honest agent waits for each ack: a few a second at most)
RATE_PER_S = 10.0
RATE_BURST = 30.0
RATE_BYTES = 256 << 10
#: seconds between writes of the coalesced presence
PRESENCE_EVERY = 0.5
_MAX_SOURCES = 100_000   # machines tracked by the rate limit and the presence
_MAX_RANGES = 10_000     # acknowledged ranges of a hello the collector looks at


def _span(seqs: list[int]) -> str:
    """A few numbers for a log line: '3', '3, 7' or '3 .. 90'."""
    return ", ".join(map(str, seqs)) if len(seqs) <= 2 else f"{min(seqs)} .. {max(seqs)}"


class RateLimit:
    """Token buckets per source, refilled continuously; thread-safe; bounded in size
    (full, idle buckets are forgotten first)."""

    def __init__(self, rate: float = RATE_PER_S, burst: float = RATE_BURST) -> None:
        self.rate, self.burst = rate, burst
        self._b: dict[str, tuple[float, float]] = {}    # source -> (tokens, at)
        self._lock = threading.Lock()

    def take(self, source: str, cost: float, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        with self._lock:
            tokens, at = self._b.get(source, (self.burst, now))
            tokens = min(self.burst, tokens + (now - at) * self.rate)
            ok = tokens >= cost
            self._b[source] = (tokens - cost if ok else tokens, now)
            if len(self._b) > _MAX_SOURCES:
                full = [k for k, (t, a) in self._b.items()
                        if t + (now - a) * self.rate >= self.burst]
                for k in full[:len(self._b) - _MAX_SOURCES // 2] or list(self._b)[:1]:
                    del self._b[k]
            return ok


def _source(key: str) -> str | None:
    """customer/machine of fleet/<customer>/<machine>/<leaf>, or None."""
    parts = key.split("/")
    return f"{parts[1]}/{parts[2]}" if len(parts) == 4 and parts[0] == "fleet" else None


class Ingestor(threading.Thread):
    def __init__(self, store: Store, max_batch: int = 256, linger: float = 0.005,
                 checkpoint_every: float = 60.0) -> None:
        super().__init__(name="ingest", daemon=True)
        self.store = store
        self.q: queue.Queue = queue.Queue(maxsize=100_000)
        self.max_batch, self.linger = max_batch, linger
        self._stop_evt = threading.Event()
        self.stats = {"batches": 0, "stored": 0, "duplicates": 0, "rejected": 0,
                      "conflicts": 0}
        self._rej_minute, self._rej_unlogged = -1, 0
        self.checkpoint_every = checkpoint_every
        self._checkpointed = time.monotonic()
        self.limit = RateLimit()
        self._busy: list[str] = []              # keys of messages put off, to count
        self._presence: dict[str, str] = {}     # key -> latest kind, to write
        self._side = threading.Lock()
        self._presence_at = 0.0

    # called from Zenoh's threads: enqueue (or put off) only
    def on_query(self, query) -> None:
        key = str(query.key_expr)
        source = _source(key)
        if source is not None:
            size = len(query.payload) if query.payload is not None else 0
            if not self.limit.take(source, 1.0 + size // RATE_BYTES):
                with self._side:
                    if len(self._busy) < _MAX_SOURCES:
                        self._busy.append(key)
                _reply(query, wire.Nack(wire.SCHEMA_VERSION,
                                        f"{wire.BUSY} {source} is over {RATE_PER_S:g} "
                                        "messages a second; send it again later"))
                return
        try:
            self.q.put_nowait(("query", query))
        except queue.Full:
            log.warning("ingest queue full: dropping a query (the agent will resend)")
            query.drop()

    def on_presence(self, sample) -> None:
        key, kind = str(sample.key_expr), str(sample.kind)
        with self._side:
            if key in self._presence or len(self._presence) < _MAX_SOURCES:
                self._presence[key] = kind

    def _side_items(self, force: bool = False) -> list:
        """The coalesced presence (at most every PRESENCE_EVERY s) and the messages put
        off since the last call, as queue items."""
        now = time.monotonic()
        with self._side:
            busy, self._busy = self._busy, []
            pres = {}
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
                items = [self.q.get(timeout=0.1)]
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

    def _process(self, items: list) -> None:
        """Validate every message and summary on its own, then write what passed in one
        transaction and reply after COMMIT. Should the transaction still fail, each
        message is written in a transaction of its own, so one bad message costs only
        its own reply (a Nack, recorded in ``rejected``), never the others'."""
        now = time.time()
        plans = [self._plan(kind, item, now) for kind, item in items]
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

    def _plan(self, kind: str, item, now: float) -> dict:
        """What to do with one queued item, decided without writing anything; whatever
        the item holds, this does not raise."""
        if kind == "busy":
            return {"kind": "busy", "key": item}
        if kind == "presence":
            key, skind = item
            try:
                cust, mach, _ = wire.keys.parse(key)
            except wire.WireError:
                return {"kind": "skip"}
            if not (is_id(cust) and is_id(mach)):
                return {"kind": "skip"}
            return {"kind": "presence", "customer": cust, "machine": mach,
                    "online": skind.upper().endswith("PUT")}
        query = item
        key = str(query.key_expr)
        plan = {"kind": "reject", "query": query, "key": key, "payload": b""}
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            plan["payload"] = payload
            msg, reason = self._validate(key, payload)
            if reason is not None:
                plan["reason"] = reason
                return plan
            plan["msg"] = msg
            if isinstance(msg, wire.Hello):
                plan["kind"] = "hello"
                return plan
            good, bad, ops, bad_ops = [], [], [], []
            for c in msg.cycles:
                why = wire.check_summary(c, now)
                if why is None:
                    good.append(c)
                else:
                    bad.append((c, why))
            for h in msg.operating:
                why = wire.check_operating(h, now)
                (ops if why is None else bad_ops).append(h if why is None else (h, why))
            plan.update(kind="batch", good=good, bad=bad, ops=ops, bad_ops=bad_ops)
        except Exception as e:         # a fault of this collector: this message's alone
            log.exception("could not validate a message on %s", key)
            plan["kind"], plan["reason"] = "reject", f"internal error: {type(e).__name__}"
        return plan

    def _commit(self, plans: list[dict], now: float) -> None:
        st = self.store
        replies: list[tuple[object, object]] = []
        rows: list[tuple[str, str, wire.CycleSummary]] = []
        ops: list[tuple[str, str, wire.OperatingHour]] = []
        rejects: list[tuple[str, str, object]] = []   # key, reason, payload (or a maker)
        messages: list[int] = []                       # rejects that are whole messages
        owners: dict[str, str] = {}                    # registered in this transaction
        st.begin()
        try:
            for plan in plans:
                kind = plan["kind"]
                if kind == "skip":
                    continue
                if kind == "busy":
                    rejects.append((plan["key"], f"{wire.BUSY} over the rate limit", b""))
                    continue
                if kind == "presence":
                    cust, mach, online = plan["customer"], plan["machine"], plan["online"]
                    st.presence(cust, mach, online, now)
                    log.info("machine %s/%s %s", cust, mach, "online" if online else "offline")
                    continue
                query, key = plan["query"], plan["key"]
                reason = plan.get("reason")
                msg = plan.get("msg")
                if reason is None:
                    owner = owners.get(msg.machine) or st.machine_owner(msg.machine)
                    if owner is not None and owner != msg.customer:
                        reason = f"machine {msg.machine} belongs to customer {owner}, " \
                                 f"not {msg.customer}"
                if reason is not None:
                    messages.append(len(rejects))
                    rejects.append((key, reason, plan["payload"]))
                    replies.append((query, wire.Nack(wire.SCHEMA_VERSION, reason)))
                    continue
                if kind == "hello":
                    st.upsert_machine(msg, now)
                    owners.setdefault(msg.machine, msg.customer)
                    acked = [(a, b) for a, b in msg.acked[:_MAX_RANGES] if a <= b]
                    replies.append((query, wire.Ack(
                        wire.SCHEMA_VERSION, 0, 0, max_seq=st.machine_seq(msg.machine),
                        missing=st.missing(msg.machine, acked), instance=st.instance)))
                    continue
                for c, why in plan["bad"]:
                    rejects.append((key, f"seq {c.seq}: {why}", _one(msg, [c], [])))
                for h, why in plan["bad_ops"]:
                    rejects.append((key, f"operating hour {h.hour}: {why}",
                                    _one(msg, [], [h])))
                first = len(rows)
                rows += [(msg.customer, msg.machine, c) for c in plan["good"]]
                ops += [(msg.customer, msg.machine, h) for h in plan["ops"]]
                replies.append((query, (first, len(rows), [(c.seq, why)
                                                           for c, why in plan["bad"]])))
            status = st.insert_cycles(rows, now)
            st.upsert_operating(ops, now)
            kept = st.reject_many(rejects, now)
            st.commit()
        except Exception:
            st.rollback()
            raise
        self.stats["rejected"] += len(rejects)
        self._log_rejections(rejects, messages, kept, now)
        # only now, after COMMIT, acknowledge
        for query, r in replies:
            if isinstance(r, tuple):
                a, b, bad = r
                mine_st = status[a:b]
                conflicts = [rows[a + k][2].seq for k, x in enumerate(mine_st)
                             if x == "conflict"]
                if conflicts:
                    log.error("machine %s sent %d summaries whose numbers hold other cycles "
                              "here (seq %s): kept in the quarantine table", rows[a][1],
                              len(conflicts), _span(conflicts))
                r = wire.Ack(wire.SCHEMA_VERSION, mine_st.count("new"),
                             mine_st.count("duplicate"), bad, conflicts=conflicts,
                             instance=st.instance)
                self.stats["conflicts"] += len(conflicts)
            _reply(query, r)
        new = status.count("new")
        self.stats["batches"] += 1
        self.stats["stored"] += new
        self.stats["duplicates"] += status.count("duplicate")
        if rows:
            log.debug("committed %d new cycles (%d duplicates)", new, len(rows) - new)

    def _fail(self, plan: dict, e: Exception, now: float) -> None:
        """A message that could not be written even alone: recorded, answered with a
        Nack (an item that is no query is dropped)."""
        if "query" not in plan:
            log.error("could not record %s: %s", plan.get("kind"), e)
            return
        reason = f"internal error: {type(e).__name__}"
        try:
            self.store.rollback()
        except Exception:
            pass
        try:
            self.store.begin()
            self.store.reject_many([(plan["key"], reason, plan["payload"])], now)
            self.store.commit()
        except Exception:
            log.exception("could not record a rejection")
            try:
                self.store.rollback()
            except Exception:
                pass
        self.stats["rejected"] += 1
        _reply(plan["query"], wire.Nack(wire.SCHEMA_VERSION, reason))

    def _log_rejections(self, rejects: list, messages: list[int], kept: list[bool],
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

    def _validate(self, key: str, payload: bytes) -> tuple[wire.Message | None, str | None]:
        if len(payload) > _MAX_PAYLOAD:
            return None, f"payload of {len(payload)} bytes exceeds {_MAX_PAYLOAD}"
        try:
            cust, mach, leaf = wire.keys.parse(key)
        except wire.WireError as e:
            return None, str(e)
        for part, what in ((cust, "customer"), (mach, "machine id")):
            why = id_problem(part, what)
            if why is not None:
                return None, why
        try:
            msg = wire.decode(payload)
        except wire.WireError as e:
            return None, str(e)
        expected = {"ingest": wire.IngestBatch, "hello": wire.Hello}.get(leaf)
        if expected is None or not isinstance(msg, expected):
            return None, f"a {type(msg).__name__} message does not belong on {key}"
        if not wire.MIN_VERSION <= msg.v <= wire.MAX_ACCEPTED:
            return None, f"schema version {msg.v} not accepted ({wire.MIN_VERSION}-" \
                         f"{wire.MAX_ACCEPTED})"
        if msg.customer != cust or msg.machine != mach:
            return None, (f"payload names {ascii(msg.customer)[1:-1][:80]}/"
                          f"{ascii(msg.machine)[1:-1][:80]} but was sent on {cust}/{mach}")
        if isinstance(msg, wire.Hello):
            why = wire.check_hello(msg)
            if why is not None:
                return None, why
        return msg, None


def _one(msg: wire.IngestBatch, cycles: list, hours: list):
    """The payload recorded for one rejected summary or hour, made only if it is kept."""
    return lambda: wire.encode(wire.IngestBatch(msg.v, msg.customer, msg.machine, cycles,
                                                hours))


def _reply(query, msg: wire.Message) -> None:
    try:
        query.reply(query.key_expr, wire.encode(msg))
    except Exception as e:   # the requester may have gone: it will resend
        log.debug("reply failed: %s", e)
    finally:
        query.drop()
