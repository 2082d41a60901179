"""The ingest thread: decode, validate, commit, then acknowledge.

Zenoh callbacks only enqueue (a slow callback stalls the link, ZENOH-NOTES); this
thread takes what is queued, at most ``max_batch`` queries or ``linger`` seconds
at a time, writes it all in one transaction and only after COMMIT replies to each
query. A message that cannot be decoded, has an unsupported version, or claims
another machine or customer than its key is recorded in ``rejected`` with the
reason and the sender's key; the service keeps going.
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
_MAX_RANGES = 10_000     # acknowledged ranges of a hello the collector looks at


def _span(seqs: list[int]) -> str:
    """A few numbers for a log line: '3', '3, 7' or '3 .. 90'."""
    return ", ".join(map(str, seqs)) if len(seqs) <= 2 else f"{min(seqs)} .. {max(seqs)}"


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

    # called from Zenoh's threads: enqueue only
    def on_query(self, query) -> None:
        try:
            self.q.put_nowait(("query", query))
        except queue.Full:
            log.warning("ingest queue full: dropping a query (the agent will resend)")

    def on_presence(self, sample) -> None:
        try:
            self.q.put_nowait(("presence", (str(sample.key_expr), str(sample.kind))))
        except queue.Full:
            pass

    def stop(self) -> None:
        """Finish what is queued, then end."""
        self._stop_evt.set()

    def run(self) -> None:
        while True:
            self._maybe_checkpoint()
            try:
                first = self.q.get(timeout=0.1)
            except queue.Empty:
                if self._stop_evt.is_set():
                    return
                continue
            items = [first]
            deadline = time.monotonic() + self.linger
            while len(items) < self.max_batch:
                try:
                    items.append(self.q.get(timeout=max(deadline - time.monotonic(), 0)))
                except queue.Empty:
                    break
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
