"""The agent's side of the fleet link: Zenoh session, acknowledged sends, live status.

Delivery is not storage (docs/fleet.md): a put can vanish silently, so summaries
travel as the payload of a query on the machine's ingest key and the
collector's reply, sent after its COMMIT, is the acknowledgement. A query that
gets no reply (collector down, link broken, commit slower than the timeout) is
simply sent again later; the collector ignores what it already has.
"""

from __future__ import annotations

import logging
import threading

import msgspec
import zenoh

from shared import wire
from shared.zconfig import agent_config

__all__ = ["Link", "SendResult"]

log = logging.getLogger("agent.link")


class _RawBatch(msgspec.Struct, array_like=True, frozen=True, tag="batch"):
    """Encodes exactly as wire.IngestBatch, from summaries already encoded in the spool."""

    v: int
    customer: str
    machine: str
    cycles: list[msgspec.Raw]
    operating: list[wire.OperatingHour] = []
    logs: list[tuple[str, float]] = []


class SendResult(msgspec.Struct, frozen=True):
    ok: bool                      # committed by the collector
    rejected: list[tuple[int, str]] = []
    reason: str | None = None     # why not ok (no reply, nack)
    refused: bool = False         # not ok because the collector refused it (a Nack)
    conflicts: list[int] = []     # seqs the collector holds with other content
    instance: str = ""            # the collector's instance (changes at its restart)
    busy: bool = False            # put off: over this machine's rate; send it again later


class Link:
    def __init__(self, connect: list[str], customer: str, machine: str, hello: wire.Hello,
                 query_timeout: float = 5.0, config_file: str | None = None,
                 tls: tuple[str, str, str] | None = None) -> None:
        self.customer, self.machine = customer, machine
        self.hello_msg = hello
        self.timeout = query_timeout
        self._ingest = wire.keys.ingest(customer, machine)
        self._hello_key = wire.keys.hello(customer, machine)
        self._enc = msgspec.msgpack.Encoder()
        self._session = zenoh.open(agent_config(connect, config_file, tls))
        self._token = self._session.liveliness().declare_token(wire.keys.alive(customer, machine))
        self._status_pub = self._session.declare_publisher(wire.keys.status(customer, machine))

    def close(self) -> None:
        try:
            self._token.undeclare()
            self._status_pub.undeclare()
            if getattr(self, "_cycle_qbl", None) is not None:
                self._cycle_qbl.undeclare()
                self._cycle_q.put(None)
        finally:
            self._session.close()

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _query(self, key: str, payload: bytes) -> wire.Message | None:
        replies = self._session.get(key, payload=payload, timeout=self.timeout)
        for r in replies:
            if r.ok is None:
                err = r.err.payload.to_bytes()[:200] if r.err is not None else b""
                log.debug("error reply on %s: %s", key, err)
                continue
            try:
                return wire.decode(r.ok.payload.to_bytes())
            except wire.WireError as e:
                log.warning("unreadable reply on %s: %s", key, e)
        return None

    def hello(self, msg: wire.Hello) -> wire.Ack | None:
        """Register the machine; the collector's Ack (its sequence high-water mark for
        the machine, what it lacks of ``msg.acked``), or None (no reply, refused)."""
        reply = self._query(self._hello_key, wire.encode(msg))
        if isinstance(reply, wire.Ack):
            log.info("registered %s/%s with the collector", self.customer, self.machine)
            return reply
        if isinstance(reply, wire.Nack):
            if reply.reason.startswith(wire.BUSY):
                log.info("collector put the registration off: %s", reply.reason)
            else:
                log.error("collector refused the registration: %s", reply.reason)
        return None

    def send(self, items: list[tuple[int, bytes]],
             operating: list[wire.OperatingHour] | None = None,
             logs: list[tuple[str, float]] | None = None) -> SendResult:
        """Send (seq, encoded summary) pairs, operating hours and the spool's replayed
        logs as one batch; ok once they are committed."""
        batch = _RawBatch(wire.SCHEMA_VERSION, self.customer, self.machine,
                          [msgspec.Raw(p) for _, p in items], operating or [], logs or [])
        reply = self._query(self._ingest, self._enc.encode(batch))
        if isinstance(reply, wire.Ack):
            return SendResult(True, list(reply.rejected), conflicts=list(reply.conflicts),
                              instance=reply.instance)
        if isinstance(reply, wire.Nack):
            if reply.reason.startswith(wire.BUSY):   # over its rate: later, as it is
                return SendResult(False, reason=reply.reason, busy=True)
            return SendResult(False, reason=f"refused: {reply.reason}", refused=True)
        return SendResult(False, reason="no reply")

    def publish_status(self, status: wire.Status) -> None:
        self._status_pub.put(wire.encode(status))

    def serve_cycles(self, ring) -> None:
        """Answer queries for recent cycles' raw signals from ``ring`` (a SignalRing).
        The Zenoh callback only enqueues; a worker thread answers."""
        import queue

        q: queue.Queue = queue.Queue(maxsize=16)

        def on_query(query) -> None:
            try:
                q.put_nowait(query)
            except queue.Full:
                query.drop()

        def worker() -> None:
            while True:
                query = q.get()
                if query is None:
                    return
                try:
                    if not wire.keys.concrete(str(query.key_expr)):
                        raise wire.WireError("ask on the machine's own key, not a key "
                                             "expression")
                    req = wire.decode(query.payload.to_bytes() if query.payload else b"")
                    if not isinstance(req, wire.CycleRequest):
                        raise wire.WireError("expected a getcycle message")
                    sig = ring.get(self.machine, req.seq)
                    reply = sig if sig is not None else wire.Nack(
                        wire.SCHEMA_VERSION, f"cycle {req.seq} is no longer on board")
                except wire.WireError as e:
                    reply = wire.Nack(wire.SCHEMA_VERSION, str(e))
                try:
                    # on this machine's own key (the query's, a wildcard, is refused)
                    query.reply(wire.keys.cycle(self.customer, self.machine),
                                wire.encode(reply))
                finally:
                    query.drop()

        self._cycle_q = q
        self._cycle_worker = threading.Thread(target=worker, name="cycles", daemon=True)
        self._cycle_worker.start()
        self._cycle_qbl = self._session.declare_queryable(
            wire.keys.cycle(self.customer, self.machine), on_query)
