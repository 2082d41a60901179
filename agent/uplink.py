"""Spool -> collector: a thread that sends what the spool holds until it is acknowledged.

Batches of up to ``batch`` summaries (and as many operating hours), oldest first; a
batch leaves the spool only when the collector's acknowledgement (sent after its
COMMIT) arrives. Failures back
off exponentially from ``backoff_min`` to ``backoff_max`` seconds; summaries the
collector rejected as implausible are dropped from the spool and logged.
"""

from __future__ import annotations

import logging
import threading

from agent.link import Link
from agent.spool import Spool
from shared import wire

__all__ = ["Uplink"]

log = logging.getLogger("agent.uplink")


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
        try:
            while not self._stop_evt.is_set():
                items = self.spool.pending(self.batch)
                ops = self.spool.pending_operating(self.batch)
                if not items and not ops:
                    self._wake.wait(0.2)
                    self._wake.clear()
                    continue
                if self.link.hello():
                    r = self.link.send(items, [wire.OperatingHour(*o[:5]) for o in ops])
                else:
                    r = None
                if r is not None and r.ok:
                    self.spool.ack([s for s, _ in items])
                    self.spool.ack_operating(ops)
                    self.sent += len(items)
                    for seq, why in r.rejected:
                        log.warning("collector rejected summary %d: %s", seq, why)
                    delay = self.backoff_min
                    continue
                log.info("collector not reached (%s); retrying in %.1f s",
                         r.reason if r else "no registration", delay)
                self._stop_evt.wait(delay)
                delay = min(delay * 2, self.backoff_max)
        finally:
            self.link.close()
