"""Per-machine token buckets: one machine cannot crowd out the others.

Each key's machine (customer/machine; under TLS, one certificate) has a bucket of
RATE_BURST messages refilled at RATE_PER_S a second, a message costing one token plus
one per full RATE_BYTES of payload (collector/ingest/handler.py answers one over it
with a "busy:" Nack).
"""

from __future__ import annotations

import threading
import time

__all__ = ["RateLimit", "RATE_PER_S", "RATE_BURST", "RATE_BYTES", "MAX_SOURCES"]

#: per machine: messages a second on average, the burst, and the payload bytes that
#: cost one more message (an honest agent waits for each ack: a few a second at most)
RATE_PER_S = 10.0
RATE_BURST = 30.0
RATE_BYTES = 256 << 10
#: machines tracked by the rate limit (and the ingest's presence)
MAX_SOURCES = 100_000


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
            if len(self._b) > MAX_SOURCES:
                full = [k for k, (t, a) in self._b.items()
                        if t + (now - a) * self.rate >= self.burst]
                for k in full[:len(self._b) - MAX_SOURCES // 2] or list(self._b)[:1]:
                    del self._b[k]
            return ok
