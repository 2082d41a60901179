"""Spool -> collector: a thread that sends what the spool holds until it is acknowledged.

First, and again whenever the collector may have changed (no reply, or an
acknowledgement from a new collector instance), a hello: the collector answers with
the highest sequence number it holds for the machine (a new spool numbers after it)
and with which of the spool's retained acknowledged summaries it no longer has
(they are sent again).

Then batches of up to ``batch`` summaries (and as many operating hours), oldest
first; a batch leaves the outbox only when the collector's acknowledgement (sent
after its COMMIT) arrives. Failures back off exponentially from ``backoff_min`` to
``backoff_max`` seconds. Nothing unsendable blocks the summaries behind it: one that
cannot be read back, one the collector rejects as implausible, one whose number it
holds with other content, and, when it refuses a batch whole, each summary it still
refuses when sent alone, go to the spool's quarantine with the reason (an error line).
A batch the collector puts off ("busy": over this machine's rate) is sent again, as it
is, after BUSY_WAIT seconds; while taking a refused batch apart too.
"""

from __future__ import annotations

import logging
import threading

import msgspec

from agent.delivery.link import Link, SendResult
from agent.delivery.quarantine import CONFLICT, unreadable
from agent.delivery.spool import Spool
from shared import seqnum, wire

__all__ = ["Uplink"]

log = logging.getLogger("agent.uplink")

#: the newest acknowledged ranges a hello lists (the collector checks those)
_HELLO_RANGES = 10_000
#: s to wait before sending again what the collector put off (over this machine's rate:
#: it refills a message's worth in a tenth of a second)
BUSY_WAIT = 0.5

#: an operating-hour row of the spool: (source, hour, logged_s, engine_s, fuel_l, rev)
Operating = tuple[str, int, float, float, float, int]


class Uplink(threading.Thread):
    def __init__(self, spool: Spool, connect: list[str], hello: wire.Hello, batch: int = 500,
                 backoff_min: float = 0.1, backoff_max: float = 5.0,
                 query_timeout: float = 5.0, config_file: str | None = None,
                 tls: tuple[str, str, str] | None = None) -> None:
        super().__init__(name="uplink", daemon=True)
        self.config_file = config_file
        self.tls = tls
        self.spool, self.connect, self.hello_msg = spool, connect, hello
        self.batch = batch
        self.backoff_min, self.backoff_max = backoff_min, backoff_max
        self.query_timeout = query_timeout
        self._stop_evt = threading.Event()
        self._wake = threading.Event()
        self.sent = 0
        self.error: BaseException | None = None
        self.link: Link | None = None
        self.ready = threading.Event()
        self.synced = threading.Event()   # the collector told where the sequence stands
        #: the start time of each log the hello asked of (hello.ask) that the collector knows
        self.known_logs: dict[str, float] = {}
        #: the last hello's max_seq when implausible (past seqnum.SEQ_SYNC_MAX), else None
        self.implausible_max: int | None = None
        self._instance = ""

    @property
    def open_link(self) -> Link:
        """The link to the collector, once ``ready`` is set without ``error``."""
        if self.link is None:
            raise RuntimeError("the uplink has no open link")
        return self.link

    def wake(self) -> None:
        """New summaries are in the spool."""
        self._wake.set()

    def stop(self) -> None:
        self._stop_evt.set()
        self._wake.set()

    def run(self) -> None:
        try:
            self.link = Link(self.connect, self.hello_msg.customer, self.hello_msg.machine,
                             self.hello_msg, self.query_timeout, self.config_file, self.tls)
        except Exception as e:   # a bad endpoint or config: report to the main thread
            self.error = e
            self.ready.set()
            return
        self.ready.set()
        delay = self.backoff_min
        need_hello = True
        try:
            while not self._stop_evt.is_set():
                if need_hello:
                    if self._hello():
                        need_hello, delay = False, self.backoff_min
                        continue
                    delay = self._back_off(delay, "no registration")
                    continue
                items = self._readable(self.spool.pending(self.batch))
                ops = self.spool.pending_operating(self.batch)
                logs = self.spool.unreported_logs(wire.LOGS_MAX)
                if not items and not ops and not logs:
                    self._wake.wait(0.2)
                    self._wake.clear()
                    continue
                r = self.open_link.send(items, [wire.OperatingHour(*o[:5]) for o in ops],
                                        logs)
                if r.ok:
                    self._acknowledged(items, ops, r)
                    self.spool.logs_reported([k for k, _ in logs])
                    need_hello = bool(r.instance) and r.instance != self._instance
                    delay = self.backoff_min
                elif r.busy:              # over the machine's rate: the same, shortly
                    self._stop_evt.wait(BUSY_WAIT)
                elif r.refused:
                    if not self._isolate(items, ops, r):
                        need_hello = True
                        delay = self._back_off(delay, "no reply")
                else:
                    need_hello = True     # maybe a new collector: register again
                    delay = self._back_off(delay, r.reason)
        finally:
            self.open_link.close()

    def _back_off(self, delay: float, why: str | None) -> float:
        log.info("collector not reached (%s); retrying in %.1f s", why, delay)
        self._stop_evt.wait(delay)
        return min(delay * 2, self.backoff_max)

    def _hello(self) -> bool:
        ranges = self.spool.acked_ranges()[-_HELLO_RANGES:]
        ack = self.open_link.hello(msgspec.structs.replace(self.hello_msg, acked=ranges))
        if ack is None:
            return False
        self.spool.sync(ack.max_seq)
        self.implausible_max = ack.max_seq if ack.max_seq > seqnum.SEQ_SYNC_MAX else None
        if self.spool.synced():
            n = self.spool.number_released()
            if n:
                log.warning("%d summaries released from the quarantine numbered after the "
                            "collector's highest number, to be sent", n)
                self._wake.set()
        if ack.missing:
            n = self.spool.resend([(int(a), int(b)) for a, b in ack.missing])
            if n:
                log.warning("the collector no longer has %d summaries it had acknowledged "
                            "(a restored or damaged database): sending them again", n)
                self._wake.set()
        if ack.instance != self._instance:
            # a collector (re)started: it may have lost hours too; reports replace, so
            # sending the retained ones again is harmless
            if self.spool.resend_operating():
                self._wake.set()
        self._instance = ack.instance
        self.known_logs = {str(k): float(t) for k, t in ack.logs}
        if self.spool.synced():      # not after an implausible max_seq (Spool.sync)
            self.synced.set()
        return True

    def _readable(self, items: list[tuple[int, bytes]]) -> list[tuple[int, bytes]]:
        good = []
        for seq, payload in items:
            why = unreadable(seq, payload)
            if why is None:
                good.append((seq, payload))
            else:
                self._quarantine(seq, why)
        return good

    def _quarantine(self, seq: int, why: str) -> None:
        self.spool.quarantine(seq, why)
        log.error("summary %d quarantined in the spool: %s", seq, why)

    def _acknowledged(self, items: list[tuple[int, bytes]], ops: list[Operating],
                      r: SendResult) -> None:
        keep = {s for s, _ in r.rejected} | set(r.conflicts)
        self.spool.ack([s for s, _ in items if s not in keep])
        self.spool.ack_operating(ops)
        self.sent += len(items) - len(keep)
        for seq, why in r.rejected:
            self._quarantine(seq, f"refused by the collector: {why}")
        for seq in r.conflicts:
            self._quarantine(seq, f"{CONFLICT} (both kept in its quarantine table)")

    def _isolate(self, items: list[tuple[int, bytes]], ops: list[Operating],
                 r: SendResult) -> bool:
        """The collector refused a batch whole: find what it refuses by sending each
        part alone; quarantine those. False when the link failed meanwhile."""
        if len(items) + len(ops) == 1:
            if items:
                self._quarantine(items[0][0], r.reason or "refused")
            else:
                log.error("operating hour %s refused by the collector: %s; dropped",
                          ops[0][:2], r.reason)
                self.spool.ack_operating(ops)
            return True
        parts: list[tuple[list[tuple[int, bytes]], list[Operating]]] = (
            [([i], []) for i in items] + [([], [o]) for o in ops])
        for part_items, part_ops in parts:
            hours = [wire.OperatingHour(*o[:5]) for o in part_ops]
            one = self.open_link.send(part_items, hours)
            while one.busy and not self._stop_evt.wait(BUSY_WAIT):
                one = self.open_link.send(part_items, hours)
            if one.ok:
                self._acknowledged(part_items, part_ops, one)
            elif one.refused:
                self._isolate(part_items, part_ops, one)
            else:
                return False
        return True
