"""The spool's quarantine: summaries that cannot be sent as they are, kept with their
reason out of the outbox's way, and put back once the cause is fixed (``release``,
``loader-agent quarantine``)."""

from __future__ import annotations

import sqlite3
import threading
import time
from contextlib import AbstractContextManager
from typing import Any

__all__ = ["QuarantineWrites"]


class QuarantineWrites:
    """The ``quarantine`` table's reads and writes of the Spool (agent/delivery/spool.py),
    on its connection, lock and transactions."""

    _db: sqlite3.Connection
    _lock: threading.RLock

    def _tx(self) -> AbstractContextManager[Any]:
        raise NotImplementedError

    def quarantine(self, seq: int, reason: str) -> None:
        """Move an unsendable summary out of the outbox, with why."""
        with self._tx():
            row = self._db.execute("SELECT payload FROM outbox WHERE seq = ?",
                                   (seq,)).fetchone()
            self._db.execute("DELETE FROM outbox WHERE seq = ?", (seq,))
            self._db.execute("INSERT INTO quarantine VALUES (?, ?, ?, ?)",
                             (seq, row[0] if row else None, reason, time.time()))

    def quarantine_rows(self) -> list[tuple[int, int, bytes | None, str, float]]:
        """(row id, seq, payload or None, reason, at) of every quarantined summary, oldest
        first."""
        with self._lock:
            return [(int(r), int(q), None if p is None else bytes(p), str(why), float(at))
                    for r, q, p, why, at in self._db.execute(
                        "SELECT rowid, seq, payload, reason, at FROM quarantine "
                        "ORDER BY rowid")]

    def release(self, rows: list[int]) -> list[tuple[int, str]]:
        """Put the quarantined summaries of these row ids back in the outbox, unsent,
        and out of the quarantine, in one transaction: a release done twice, or cut
        short, sends each once (the collector adds nothing for a cycle it holds). A
        summary whose number the outbox holds with other content stays; returned as
        (seq, why)."""
        kept: list[tuple[int, str]] = []
        now = time.time()
        with self._tx():
            for rid in rows:
                row = self._db.execute("SELECT seq, payload FROM quarantine WHERE rowid = ?",
                                       (rid,)).fetchone()
                if row is None or row[1] is None:
                    continue
                seq, payload = int(row[0]), bytes(row[1])
                held = self._db.execute("SELECT payload FROM outbox WHERE seq = ?",
                                        (seq,)).fetchone()
                if held is not None and bytes(held[0]) != payload:
                    kept.append((seq, "the outbox holds another summary under this number"))
                    continue
                if held is None:
                    self._db.execute("INSERT INTO outbox VALUES (?, ?, ?, NULL)",
                                     (seq, payload, now))
                else:
                    self._db.execute("UPDATE outbox SET acked = NULL WHERE seq = ?", (seq,))
                self._db.execute("DELETE FROM quarantine WHERE rowid = ?", (rid,))
        return kept

    def quarantined(self) -> list[tuple[int, str]]:
        """(seq, reason) of every quarantined summary, oldest first."""
        with self._lock:
            return [(int(a), b) for a, b in self._db.execute(
                "SELECT seq, reason FROM quarantine ORDER BY rowid")]
