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
        now = time.time()
        st = self.store
        replies: list[tuple[object, wire.Message]] = []
        rows: list[tuple[str, str, wire.CycleSummary]] = []
        ops: list[tuple[str, str, wire.OperatingHour]] = []
        st.begin()
        try:
            for kind, item in items:
                if kind == "presence":
                    key, skind = item
                    try:
                        cust, mach, _ = wire.keys.parse(key)
                    except wire.WireError:
                        continue
                    online = skind.upper().endswith("PUT")
                    st.presence(cust, mach, online, now)
                    log.info("machine %s/%s %s", cust, mach, "online" if online else "offline")
                    continue
                query = item
                key = str(query.key_expr)
                payload = query.payload.to_bytes() if query.payload is not None else b""
                msg, reason = self._validate(key, payload)
                if reason is not None:
                    st.reject(key, reason, payload, now)
                    self.stats["rejected"] += 1
                    log.warning("rejected a message on %s: %s", key, reason)
                    replies.append((query, wire.Nack(wire.SCHEMA_VERSION, reason)))
                    continue
                if isinstance(msg, wire.Hello):
                    st.upsert_machine(msg, now)
                    acked = [(int(a), int(b)) for a, b in msg.acked[:_MAX_RANGES] if a <= b]
                    replies.append((query, wire.Ack(
                        wire.SCHEMA_VERSION, 0, 0, max_seq=st.machine_seq(msg.machine),
                        missing=st.missing(msg.machine, acked), instance=st.instance)))
                    continue
                bad = []
                mine = []
                for c in msg.cycles:
                    why = wire.check_summary(c, now)
                    if why is None:
                        mine.append(c)
                    else:
                        bad.append((c.seq, why))
                        st.reject(key, f"seq {c.seq}: {why}", wire.encode(
                            wire.IngestBatch(msg.v, msg.customer, msg.machine, [c])), now)
                first = len(rows)
                rows += [(msg.customer, msg.machine, c) for c in mine]
                for h in msg.operating:
                    why = wire.check_operating(h, now)
                    if why is None:
                        ops.append((msg.customer, msg.machine, h))
                    else:
                        self.stats["rejected"] += 1
                        log.warning("rejected an operating hour of %s/%s: %s", msg.customer,
                                    msg.machine, why)
                        st.reject(key, f"operating hour {h.hour}: {why}", wire.encode(
                            wire.IngestBatch(msg.v, msg.customer, msg.machine, [], [h])), now)
                replies.append((query, (first, len(rows), bad)))
            status = st.insert_cycles(rows, now)
            st.upsert_operating(ops, now)
            st.commit()
        except Exception:
            st.rollback()
            raise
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
                self.stats["rejected"] += len(bad)
                self.stats["conflicts"] += len(conflicts)
            try:
                query.reply(query.key_expr, wire.encode(r))
            except Exception as e:   # the requester may have gone: it will resend
                log.debug("reply failed: %s", e)
            finally:
                query.drop()
        new = status.count("new")
        self.stats["batches"] += 1
        self.stats["stored"] += new
        self.stats["duplicates"] += status.count("duplicate")
        if rows:
            log.debug("committed %d new cycles (%d duplicates)", new, len(rows) - new)

    def _validate(self, key: str, payload: bytes) -> tuple[wire.Message | None, str | None]:
        if len(payload) > _MAX_PAYLOAD:
            return None, f"payload of {len(payload)} bytes exceeds {_MAX_PAYLOAD}"
        try:
            cust, mach, leaf = wire.keys.parse(key)
        except wire.WireError as e:
            return None, str(e)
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
            return None, (f"payload names {msg.customer}/{msg.machine} but was sent on "
                          f"{cust}/{mach}")
        owner = self.store.machine_owner(mach)
        if owner is not None and owner != cust:
            return None, f"machine {mach} belongs to customer {owner}, not {cust}"
        return msg, None
