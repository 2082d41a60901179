"""The spool's quarantine: summaries that cannot be sent as they are, kept with their
reason out of the outbox's way, and put back once the cause is fixed (``release``,
``loader-agent quarantine``)."""

from __future__ import annotations

import sqlite3
import threading
import time
from contextlib import AbstractContextManager
from typing import Any, Protocol

import msgspec

from shared import wire

__all__ = ["QuarantineWrites", "unreadable", "CONFLICT"]

_summary = msgspec.msgpack.Decoder(wire.CycleSummary)
#: why a summary the collector holds another cycle under its number is quarantined
CONFLICT = "the collector holds another cycle under this number"


def unreadable(seq: int, payload: bytes) -> str | None:
    """Why a spooled summary cannot be sent as it is, or None."""
    try:
        c = _summary.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        return f"unreadable in the spool: {e}"
    if c.seq != seq:
        return f"the spool entry {seq} holds summary {c.seq}"
    return None


class _Spool(Protocol):
    """What the quarantine uses of the Spool it is part of."""

    _db: sqlite3.Connection
    _lock: threading.RLock

    def _tx(self) -> AbstractContextManager[Any]: ...
    def _set(self, key: str, value: str) -> None: ...
    def _room(self, first: int, n: int) -> None: ...
    def next_seq(self) -> int: ...


class QuarantineWrites:
    """The ``quarantine`` table's reads and writes of the Spool (agent/delivery/spool.py),
    on its connection, lock and transactions."""

    def quarantine(self: _Spool, seq: int, reason: str) -> None:
        """Move an unsendable summary out of the outbox, with why."""
        with self._tx():
            row = self._db.execute("SELECT payload FROM outbox WHERE seq = ?",
                                   (seq,)).fetchone()
            self._db.execute("DELETE FROM outbox WHERE seq = ?", (seq,))
            self._db.execute("INSERT INTO quarantine VALUES (?, ?, ?, ?)",
                             (seq, row[0] if row else None, reason, time.time()))

    def quarantine_rows(self: _Spool) -> list[tuple[int, int, bytes | None, str, float]]:
        """(row id, seq, payload or None, reason, at) of every quarantined summary, oldest
        first."""
        with self._lock:
            return [(int(r), int(q), None if p is None else bytes(p), str(why), float(at))
                    for r, q, p, why, at in self._db.execute(
                        "SELECT rowid, seq, payload, reason, at FROM quarantine "
                        "ORDER BY rowid")]

    def release(self: _Spool, rows: list[tuple[int, bool]]) -> None:
        """Put the quarantined summaries of these (row id, new number) back to be sent,
        out of the quarantine, in one transaction: a release done twice, or cut short,
        sends each once (the collector adds nothing for a cycle it holds). One as it is
        goes back in the outbox, unsent; one to get a new number (or whose number the
        outbox holds with other content) waits in ``released`` for the uplink's next
        hello, after which it is numbered (``number_released``), its old number kept in
        the outbox as acknowledged for the retention, so that a replay of its log does
        not send it under that number again."""
        now = time.time()
        with self._tx():
            for rid, renumber in rows:
                row = self._db.execute("SELECT seq, payload FROM quarantine WHERE rowid = ?",
                                       (rid,)).fetchone()
                if row is None or row[1] is None:
                    continue
                seq, payload = int(row[0]), bytes(row[1])
                held = self._db.execute("SELECT payload FROM outbox WHERE seq = ?",
                                        (seq,)).fetchone()
                if renumber or (held is not None and bytes(held[0]) != payload):
                    self._db.execute("INSERT INTO released VALUES (?)", (payload,))
                    if held is None:     # the old number stays taken, as acknowledged: a
                        self._db.execute(  # replay of its log does not send it again
                            "INSERT INTO outbox VALUES (?, ?, ?, ?)", (seq, payload, now, now))
                elif held is None:
                    self._db.execute("INSERT INTO outbox VALUES (?, ?, ?, NULL)",
                                     (seq, payload, now))
                else:
                    self._db.execute("UPDATE outbox SET acked = NULL WHERE seq = ?", (seq,))
                self._db.execute("DELETE FROM quarantine WHERE rowid = ?", (rid,))

    def number_released(self: _Spool) -> int:
        """Give the released summaries that need one a new number each, from the next,
        into the outbox; called once the collector said where the machine's sequence
        stands (a hello), so the numbers follow its highest. How many there were."""
        now = time.time()
        with self._tx():
            rows = self._db.execute("SELECT rowid, payload FROM released ORDER BY rowid"
                                    ).fetchall()
            if not rows:
                return 0
            first = self.next_seq()
            self._room(first, len(rows))
            for k, (rid, payload) in enumerate(rows):
                c = msgspec.structs.replace(_summary.decode(payload), seq=first + k)
                self._db.execute("INSERT INTO outbox VALUES (?, ?, ?, NULL)",
                                 (first + k, wire.encode(c), now))
                self._db.execute("DELETE FROM released WHERE rowid = ?", (rid,))
            self._set("next_seq", str(first + len(rows)))
            self._set("reserved_by", "")
            return len(rows)

    def released_count(self: _Spool) -> int:
        """Released summaries waiting for a new number."""
        with self._lock:
            return int(self._db.execute("SELECT count(*) FROM released").fetchone()[0])

    def quarantined(self: _Spool) -> list[tuple[int, str]]:
        """(seq, reason) of every quarantined summary, oldest first."""
        with self._lock:
            return [(int(a), b) for a, b in self._db.execute(
                "SELECT seq, reason FROM quarantine ORDER BY rowid")]
