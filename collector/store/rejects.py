"""Rejected messages, recorded sampled: every one counted, a few kept whole."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from collector.store.base import Connected
from shared import wire
from shared.ids import is_id

__all__ = ["RejectWrites", "reject_source", "REJECT_SAMPLE", "REJECT_SAMPLE_ALL",
           "REJECT_PAYLOAD", "REJECT_SOURCES", "Payload"]

#: rows in ``rejected`` per source (customer/machine) and minute, and in all per minute;
#: the payload kept in each, bytes; distinct sources counted apart per minute
REJECT_SAMPLE = 20
REJECT_SAMPLE_ALL = 200
REJECT_PAYLOAD = 1024
REJECT_SOURCES = 1000


def reject_source(key: str) -> str:
    """Whom a rejected message is counted against: the customer/machine of its key, or
    "(invalid key)" when the key names no valid ids."""
    parts = str(key).split("/")
    if len(parts) == 4 and parts[0] == wire.keys.ROOT and is_id(parts[1]) and is_id(parts[2]):
        return f"{parts[1]}/{parts[2]}"
    return "(invalid key)"



#: a rejected message's payload, or a function making it (called only if it is kept)
Payload = bytes | Callable[[], bytes]


class RejectWrites(Connected):
    """The ``rejected`` and ``rejected_counts`` writes of the Store, with the sampling
    state of the current minute."""

    def _reset_rejects(self) -> None:
        #: rejections recorded in the current minute, per source and in all (sampling)
        self._rej_minute = -1
        self._rej_rows: dict[str, int] = {}
        self._rej_all = 0

    def reject(self, key: str, reason: str, payload: bytes, now: float) -> None:
        self.reject_many([(key, reason, payload)], now)

    def reject_many(self, items: list[tuple[str, str, Payload]],
                    now: float) -> list[bool]:
        """Record rejections (key, reason, payload or a function making it), sampled:
        every one is counted in ``rejected_counts`` (per UTC minute and source, the key's
        customer/machine); only the first REJECT_SAMPLE per source and minute, and
        REJECT_SAMPLE_ALL in all, get a row in ``rejected``, with the payload cut to
        REJECT_PAYLOAD bytes. One multi-row INSERT for each table. Per item: whether
        it got its row in ``rejected``."""
        if not items:
            return []
        minute = int(now // 60) * 60
        if minute != self._rej_minute:
            self._rej_minute, self._rej_rows, self._rej_all = minute, {}, 0
        kept: list[bool] = []
        rows: list[Any] = []
        counts: dict[str, int] = {}
        for key, reason, payload in items:
            src = reject_source(key)
            if src not in self._rej_rows and len(self._rej_rows) >= REJECT_SOURCES:
                src = "(others)"
            n = self._rej_rows.get(src, 0)
            keep = n < REJECT_SAMPLE and self._rej_all < REJECT_SAMPLE_ALL
            if keep:
                self._rej_rows[src] = n + 1
                self._rej_all += 1
                data = payload() if callable(payload) else payload
                rows += [now, key[:256], reason[:1000], bytes(data[:REJECT_PAYLOAD])]
            else:
                self._rej_rows.setdefault(src, n)
            kept.append(keep)
            counts[src] = counts.get(src, 0) + 1
        if rows:
            self._run("INSERT INTO rejected VALUES "
                      + ", ".join(["(to_timestamp(?), ?, ?, ?)"] * (len(rows) // 4)), rows)
        params = [x for src, n in counts.items() for x in (minute, src, n)]
        self._run("INSERT INTO rejected_counts VALUES "
                  + ", ".join(["(to_timestamp(?), ?, ?)"] * len(counts))
                  + " ON CONFLICT (source, minute) DO UPDATE SET count = count + "
                    "excluded.count", params)
        return kept
