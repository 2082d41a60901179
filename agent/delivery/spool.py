"""The on-board outbox: every cycle summary is durable here before it is sent, and
leaves only when the collector has acknowledged it as committed.

SQLite in WAL mode with ``synchronous=FULL``: a summary whose ``put`` returned
survives SIGKILL and power loss. One spool belongs to one machine; its sequence
numbers continue across restarts. A replayed log is registered by its content
hash, so replaying it again (or after a crash) gives its cycles the same numbers.
A log with absolute (epoch) time numbers its cycles from its own start time in
tenths of a second, so logs of one machine get distinct, time-ordered numbers even
when replayed through different spools.

Operating hours (per source and UTC hour: seconds logged, seconds with the engine
running, fuel) wait in their own table until acknowledged; a newer report of an hour
replaces the older one, so the collector always ends up with the latest.

Size bound: at most ``max_rows`` unsent summaries (default 2 million, about
200 MB at ~90 bytes each: weeks offline). Past the bound the oldest unsent
summaries are dropped, counted in ``dropped()`` and logged, so the newest
operation always gets through.

Acknowledged summaries are kept for ``retain_days`` (default 7), at most
``retain_max`` of them (the newest): a collector that lost its tail (a restored
backup, a torn WAL) says which of them it no longer has, and they are sent again.

Numbering: a new spool learns where its machine's sequence stands from the collector
(``sync``, the answer to the first hello) before it numbers anything, so a replaced
storage card or a reinstalled agent never reuses a number the collector holds.

Quarantine: a summary that cannot be read back, or that the collector refuses for good
(implausible, or a number it holds with other content), leaves the outbox for the
``quarantine`` table with its reason, so it never blocks the ones behind it; released,
it goes back, or through ``released`` to a new number (agent/delivery/quarantine.py).
"""

from __future__ import annotations

import logging
import sqlite3
import threading
import time
from pathlib import Path

from agent.delivery.quarantine import QuarantineWrites
from shared import seqnum, wire
from shared.errors import UsageError

__all__ = ["Spool", "SpoolError"]

log = logging.getLogger("agent.spool")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS outbox (seq INTEGER PRIMARY KEY, payload BLOB NOT NULL,
                                   created REAL NOT NULL, acked REAL);
CREATE TABLE IF NOT EXISTS quarantine (seq INTEGER NOT NULL, payload BLOB,
                                       reason TEXT NOT NULL, at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS released (payload BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS logs (log_key TEXT PRIMARY KEY, first_seq INTEGER NOT NULL,
                                 start_time REAL NOT NULL, n_cycles INTEGER,
                                 reported INTEGER NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS operating (source TEXT NOT NULL, hour INTEGER NOT NULL,
                                      logged_s REAL NOT NULL, engine_s REAL NOT NULL,
                                      fuel_l REAL NOT NULL, rev INTEGER NOT NULL,
                                      acked REAL, PRIMARY KEY (source, hour));
"""


_INDEXES = """
CREATE INDEX IF NOT EXISTS outbox_unsent ON outbox (seq) WHERE acked IS NULL;
CREATE INDEX IF NOT EXISTS outbox_acked ON outbox (acked) WHERE acked IS NOT NULL;
"""

#: s between two trims of the acknowledged summaries kept for resending
_TRIM_EVERY = 30.0


class SpoolError(UsageError):
    """A spool that cannot be used (wrong machine, unreadable)."""


class Spool(QuarantineWrites):
    @classmethod
    def existing(cls, directory: str | Path) -> Spool:
        """The spool in ``directory``, whichever machine's; SpoolError when there is
        none (nothing is created)."""
        path = Path(directory) / "spool.sqlite3"
        if not path.is_file():
            raise SpoolError(f"{directory}: no spool here (no spool.sqlite3)")
        try:
            con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=30)
            try:
                meta = dict(con.execute("SELECT key, value FROM meta WHERE key IN "
                                        "('machine', 'customer')").fetchall())
            finally:
                con.close()
        except sqlite3.Error as e:
            raise SpoolError(f"{directory}: cannot read the spool: {e}") from None
        if "machine" not in meta or "customer" not in meta:
            raise SpoolError(f"{directory}: the spool names no machine")
        return cls(directory, meta["machine"], meta["customer"])

    def __init__(self, directory: str | Path, machine: str, customer: str,
                 max_rows: int = 2_000_000, retain_days: float = 7.0,
                 retain_max: int = 200_000) -> None:
        self.dir = Path(directory)
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            self.path = self.dir / "spool.sqlite3"
            # SQLite follows a link at its file (or its journal's, WAL's, shared
            # memory's) and would write wherever it leads: a link planted in the spool's
            # directory is refused, never followed
            for f in (self.path, *(self.dir / f"spool.sqlite3{x}"
                                   for x in ("-wal", "-shm", "-journal"))):
                if f.is_symlink():
                    raise SpoolError(f"{f}: a symbolic link; refusing to write through it "
                                     "(a spool's files are its own: remove the link)")
            self._db = sqlite3.connect(self.path, isolation_level=None, timeout=30,
                                       check_same_thread=False)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(_SCHEMA)
            cols = {r[1] for r in self._db.execute("PRAGMA table_info(outbox)")}
            if "acked" not in cols:        # a spool written before acknowledged retention
                self._db.execute("ALTER TABLE outbox ADD COLUMN acked REAL")
            if "acked" not in {r[1] for r in self._db.execute("PRAGMA table_info(operating)")}:
                self._db.execute("ALTER TABLE operating ADD COLUMN acked REAL")
            if "reported" not in {r[1] for r in self._db.execute("PRAGMA table_info(logs)")}:
                # a spool from before the collector kept replayed logs: report them all
                self._db.execute("ALTER TABLE logs ADD COLUMN reported INTEGER NOT NULL "
                                 "DEFAULT 0")
            self._db.executescript(_INDEXES)
        except (OSError, sqlite3.Error) as e:
            raise SpoolError(f"{directory}: cannot open the spool: {e}") from None
        self.max_rows = max_rows
        self.retain_s, self.retain_max = retain_days * 86400.0, retain_max
        self._trimmed = 0.0
        self.machine, self.customer = machine, customer
        self._lock = threading.RLock()   # one connection, shared by the agent's threads
        owner = self._meta("machine")
        if owner is None:
            with self._tx():
                self._set("machine", machine)
                self._set("customer", customer)
                self._set("next_seq", "0")
                self._set("dropped", "0")
        elif owner != machine or self._meta("customer") != customer:
            raise SpoolError(
                f"{self.dir}: this spool belongs to machine {owner!r} of customer "
                f"{self._meta('customer')!r}, not {machine!r} of {customer!r}")

    # -- bookkeeping -------------------------------------------------------------------
    def _meta(self, key: str) -> str | None:
        with self._lock:
            row = self._db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else row[0]

    def _set(self, key: str, value: str) -> None:
        self._db.execute("INSERT INTO meta VALUES (?, ?) ON CONFLICT(key) DO UPDATE "
                         "SET value = excluded.value", (key, value))

    def _tx(self):
        db, lock = self._db, self._lock

        class _T:
            def __enter__(self_):
                lock.acquire()
                db.execute("BEGIN IMMEDIATE")

            def __exit__(self_, et, ev, tb):
                try:
                    db.execute("COMMIT" if et is None else "ROLLBACK")
                finally:
                    lock.release()
        return _T()

    def next_seq(self) -> int:
        return int(self._meta("next_seq") or 0)

    def dropped(self) -> int:
        return int(self._meta("dropped") or 0)

    # -- logs and sequence numbers -------------------------------------------------------
    def register_log(self, log_key: str, start_time: float, block: int,
                     first: int | None = None, report: bool = True) -> tuple[int, float]:
        """(first_seq, start_time) for a replayed log. The first registration reserves
        ``block`` numbers (an upper bound of its cycles: its sample count) from
        ``first`` if given (a number the log itself determines), else from next_seq, and
        keeps the start time; a later one, after a crash or to replay it again, returns
        the same, so its cycles get the same numbers whatever else happened between."""
        with self._tx():
            row = self._db.execute("SELECT first_seq, start_time FROM logs WHERE log_key = ?",
                                   (log_key,)).fetchone()
            if row:
                return int(row[0]), float(row[1])
            if first is None:
                first = self.next_seq()
            self._room(first, block)
            self._db.execute("INSERT INTO logs VALUES (?, ?, ?, NULL, ?)",
                             (log_key, first, start_time, 0 if report else 1))
            self._set("next_seq", str(max(self.next_seq(), first + block)))
            self._set("reserved_by", log_key)
            return first, start_time

    def has_log(self, log_key: str) -> bool:
        with self._lock:
            return self._db.execute("SELECT 1 FROM logs WHERE log_key = ?",
                                    (log_key,)).fetchone() is not None

    def unreported_logs(self, n: int) -> list[tuple[str, float]]:
        """(key, start time) of up to ``n`` registered logs in relative time the collector
        has not acknowledged yet, the oldest first: sent with the batches so it can give
        a new spool the same start for the same log."""
        with self._lock:
            return [(str(k), float(t)) for k, t in self._db.execute(
                "SELECT log_key, start_time FROM logs WHERE reported = 0 ORDER BY rowid "
                "LIMIT ?", (n,))]

    def logs_reported(self, keys: list[str]) -> None:
        """The collector committed these registrations."""
        with self._tx():
            self._db.executemany("UPDATE logs SET reported = 1 WHERE log_key = ?",
                                 [(k,) for k in keys])

    def finish_log(self, log_key: str, n_cycles: int) -> None:
        """The log was identified to its end: give back the unused reserved numbers if
        nothing was reserved after it."""
        with self._tx():
            first = self._db.execute("SELECT first_seq FROM logs WHERE log_key = ?",
                                     (log_key,)).fetchone()[0]
            self._db.execute("UPDATE logs SET n_cycles = ? WHERE log_key = ?",
                             (n_cycles, log_key))
            if self._meta("reserved_by") == log_key:
                self._set("next_seq", str(int(first) + n_cycles))
                self._set("reserved_by", "")

    def _room(self, first: int, n: int) -> None:
        """SpoolError unless numbers first .. first + n - 1 are within the wire's bound."""
        if first < 0 or first + n - 1 > wire.SEQ_MAX:
            raise SpoolError(f"{self.dir}: numbers {first} .. {first + n - 1} would pass "
                             f"the sequence bound {wire.SEQ_MAX} (docs/wire.md)")

    def allocate(self, n: int = 1) -> int:
        """Reserve n sequence numbers for live operation; returns the first."""
        with self._tx():
            first = self.next_seq()
            self._room(first, n)
            self._set("next_seq", str(first + n))
            self._set("reserved_by", "")
            return first

    # -- the outbox ------------------------------------------------------------------------
    def put(self, items: list[tuple[int, bytes]]) -> int:
        """Store (seq, encoded summary) pairs durably; a seq already stored (unsent, or
        acknowledged and still retained) is kept. Returns how many were new."""
        if not items:
            return 0
        now = time.time()
        with self._tx():
            before = self._db.total_changes
            self._db.executemany("INSERT OR IGNORE INTO outbox VALUES (?, ?, ?, NULL)",
                                 [(s, p, now) for s, p in items])
            added = self._db.total_changes - before
            over = self.pending_count() - self.max_rows
            if over > 0:
                self._db.execute("DELETE FROM outbox WHERE seq IN (SELECT seq FROM outbox "
                                 "WHERE acked IS NULL ORDER BY seq LIMIT ?)", (over,))
                self._set("dropped", str(self.dropped() + over))
                log.warning("spool full (%d summaries): dropped the %d oldest unsent",
                            self.max_rows, over)
        return added

    def pending_count(self) -> int:
        with self._lock:
            return int(self._db.execute(
                "SELECT count(*) FROM outbox WHERE acked IS NULL").fetchone()[0])

    def pending(self, limit: int, after: int = -1) -> list[tuple[int, bytes]]:
        with self._lock:
            return self._db.execute("SELECT seq, payload FROM outbox WHERE acked IS NULL "
                                    "AND seq > ? ORDER BY seq LIMIT ?",
                                    (after, limit)).fetchall()

    def ack(self, seqs: list[int]) -> None:
        """The collector committed these: keep them as acknowledged for the retention
        (durably: a restart never sends them as new, nor forgets they were sent)."""
        if not seqs:
            return
        now = time.time()
        with self._tx():
            self._db.executemany("UPDATE outbox SET acked = ? WHERE seq = ?",
                                 [(now, s) for s in seqs])
            if now - self._trimmed >= _TRIM_EVERY:
                self._trim(now)

    def _trim(self, now: float) -> None:
        """Forget acknowledged summaries past the retention (age, then count)."""
        self._trimmed = now
        self._db.execute("DELETE FROM outbox WHERE acked IS NOT NULL AND acked < ?",
                         (now - self.retain_s,))
        over = self.acked_count() - self.retain_max
        if over > 0:
            self._db.execute("DELETE FROM outbox WHERE seq IN (SELECT seq FROM outbox "
                             "WHERE acked IS NOT NULL ORDER BY acked, seq LIMIT ?)", (over,))

    def acked_count(self) -> int:
        with self._lock:
            return int(self._db.execute(
                "SELECT count(*) FROM outbox WHERE acked IS NOT NULL").fetchone()[0])

    def acked_ranges(self) -> list[tuple[int, int]]:
        """The retained acknowledged seqs as inclusive ranges [lo, hi], ascending."""
        with self._lock:
            return [(int(a), int(b)) for a, b in self._db.execute(
                "SELECT min(seq), max(seq) FROM (SELECT seq, seq - row_number() OVER "
                "(ORDER BY seq) AS g FROM outbox WHERE acked IS NOT NULL) "
                "GROUP BY g ORDER BY 1")]

    def resend(self, ranges: list[tuple[int, int]]) -> int:
        """The collector no longer has these acknowledged summaries: send them again.
        Returns how many of them the spool still held."""
        if not ranges:
            return 0
        with self._tx():
            before = self._db.total_changes
            self._db.executemany("UPDATE outbox SET acked = NULL WHERE acked IS NOT NULL "
                                 "AND seq BETWEEN ? AND ?", ranges)
            return self._db.total_changes - before

    # -- numbering against the collector ---------------------------------------------------
    def synced(self) -> bool:
        """Has a collector told this spool where its machine's sequence stands?"""
        return self._meta("synced") == "1"

    def sync(self, collector_max_seq: int) -> bool:
        """The collector holds numbers up to ``collector_max_seq`` for this machine:
        number after it from now on. True when that moved the next number up. A claim
        past SEQ_SYNC_MAX (a hostile collector, or a forged summary there) moves
        nothing and leaves a spool that never synced unsynced, numbering nothing: an
        error line says so (docs/wire.md#sequence-numbers)."""
        if collector_max_seq > seqnum.SEQ_SYNC_MAX:
            log.error("the collector claims this machine's highest sequence number is %d, "
                      "past %d: not numbering after it (%s)", collector_max_seq,
                      seqnum.SEQ_SYNC_MAX, "keeping this spool's numbering" if self.synced()
                      else "this new spool numbers nothing until a collector answers "
                           "with a plausible number")
            return False
        with self._tx():
            moved = collector_max_seq + 1 > self.next_seq()
            if moved:
                self._set("next_seq", str(collector_max_seq + 1))
                self._set("reserved_by", "")
            self._set("synced", "1")
        if moved:
            log.info("the collector holds this machine's cycles up to seq %d: numbering "
                     "from %d", collector_max_seq, collector_max_seq + 1)
        return moved

    # -- operating hours -------------------------------------------------------------------
    def put_operating(self, source: str, rows: list[tuple[int, float, float, float]]) -> None:
        """Store (hour, logged_s, engine_s, fuel_l) of ``source`` durably: a row replaces
        the one of the same (source, hour) and is then due to be sent (again)."""
        if not rows:
            return
        with self._tx():
            self._db.executemany(
                "INSERT INTO operating VALUES (?, ?, ?, ?, ?, 1, NULL) ON CONFLICT(source, hour) "
                "DO UPDATE SET logged_s = excluded.logged_s, engine_s = excluded.engine_s, "
                "fuel_l = excluded.fuel_l, rev = operating.rev + 1, acked = NULL",
                [(source, h, a, b, c) for h, a, b, c in rows])
            over = self._db.execute("SELECT count(*) FROM operating").fetchone()[0] \
                - self.max_rows
            if over > 0:   # weeks offline: the oldest hours go first, as summaries do
                self._db.execute("DELETE FROM operating WHERE rowid IN (SELECT rowid FROM "
                                 "operating ORDER BY hour LIMIT ?)", (over,))

    def pending_operating(self, limit: int) -> list[tuple[str, int, float, float, float, int]]:
        """(source, hour, logged_s, engine_s, fuel_l, rev) not yet acknowledged."""
        with self._lock:
            return self._db.execute("SELECT source, hour, logged_s, engine_s, fuel_l, rev "
                                    "FROM operating WHERE acked IS NULL ORDER BY hour LIMIT ?",
                                    (limit,)).fetchall()

    def ack_operating(self, rows: list[tuple[str, int, float, float, float, int]]) -> None:
        """The collector committed these: keep each, as acknowledged, for the retention
        (unless it changed since it was read: then it is due again)."""
        if rows:
            now = time.time()
            with self._tx():
                self._db.executemany("UPDATE operating SET acked = ? WHERE source = ? AND "
                                     "hour = ? AND rev = ?",
                                     [(now, r[0], r[1], r[5]) for r in rows])
                self._db.execute("DELETE FROM operating WHERE acked < ?",
                                 (now - self.retain_s,))

    def resend_operating(self) -> int:
        """Send every retained operating hour again (a report replaces the collector's
        row of the same source and hour, so this never counts an hour twice)."""
        with self._tx():
            before = self._db.total_changes
            self._db.execute("UPDATE operating SET acked = NULL WHERE acked IS NOT NULL")
            return self._db.total_changes - before

    def close(self) -> None:
        with self._lock:
            self._db.close()
