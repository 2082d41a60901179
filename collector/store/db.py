"""The fleet database (DuckDB): the Store the collector writes through.

One writer: the ingest thread owns the write connection (DuckDB allows one writing
process; within it, cursors share the database). Cycles are keyed by
(machine_id, seq), so a batch sent twice adds nothing (ON CONFLICT DO NOTHING).
The tables are in collector/store/schema.py, the views in collector/usage/views.py
(both described in docs/database.md).
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import duckdb
import numpy as np

from collector.query.guard import QueryError
from collector.query.rows import Rows
from collector.store.cycles import CycleWrites
from collector.store.fields import check_machine_field, check_zone
from collector.store.rejects import RejectWrites
from collector.store.schema import SHARD_KEY, migrate, new_shard_id
from collector.usage.views import create_views
from shared import duck, wire
from shared.errors import UsageError
from shared.ids import check_id

__all__ = ["Store", "mark_path"]


def mark_path(db: str | Path) -> Path:
    """Where the collector notes how many ingest transactions it has committed."""
    return Path(str(db) + ".commits")



def _wal_hint(path: Path, e: duckdb.Error) -> UsageError | None:
    """What to do about a write-ahead log DuckDB cannot replay (flipped bytes, a bad
    disk), in one line; None for any other error. DuckDB refuses the whole file then;
    without the WAL the file opens as of its last checkpoint, and the agents' retention
    sends again what the lost commits held (docs/fleet.md, Collector durability)."""
    text = " ".join(str(e).split())
    if "WAL" not in text or not any(w in text for w in ("Corrupt", "checksum", "replaying")):
        return None
    wal = f"{path}.wal"
    return UsageError(
        f"{wal} is damaged and cannot be replayed ({text}); to start again, move it "
        f"aside (mv {wal} {wal}.damaged): the database then opens as of its last "
        "checkpoint, what was only in the WAL (at most --checkpoint-every seconds of "
        "commits) is lost, and the agents send it again from their retention")


class Store(CycleWrites, RejectWrites):
    """The database file opened for writing: its tables brought to this release's
    (collector/store/schema.py), the views created, the commit count checked."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._mark = mark_path(self.path)
        try:
            noted: int | None = int(self._mark.read_text().split()[0])
        except (OSError, ValueError, IndexError):
            noted = None
        try:
            self.con = duck.connect(str(self.path))
        except duckdb.Error as e:
            hint = _wal_hint(self.path, e)
            if hint is None:
                raise
            raise hint from None
        migrate(self.con)
        create_views(self.con)
        # the SQL face's own connection to the same database, used by one thread only
        # (each further SQL worker takes its own: reader_cursor())
        self.reader = self.con.cursor()
        self.instance = uuid.uuid4().hex[:12]    # changes at every start: agents re-hello
        rows = self._run("SELECT value FROM collector_state WHERE key = 'commits'")
        if not rows:
            self._run("INSERT INTO collector_state VALUES ('commits', 0)")
        self.commits = int(rows[0][0]) if rows else 0
        # this database's name in a lake shared by several collectors (publish/lake.py)
        if not self._run("SELECT 1 FROM collector_state WHERE key = ?", [SHARD_KEY]):
            self._run("INSERT INTO collector_state VALUES (?, ?)", [SHARD_KEY, new_shard_id()])
        self._latest = {}
        self._reset_rejects()
        #: transactions this collector had committed that the file no longer holds
        self.lost_commits = max(noted - self.commits, 0) if noted is not None else 0
        self._note()

    def confine(self, allowed_dirs: Sequence[str | Path] = (),
                memory_limit: str | None = None) -> None:
        """Lock the database down for serving queries: no file access but the database's
        own files (its spill directory included) and ``allowed_dirs`` (the Parquet
        export), an optional memory limit (DuckDB's syntax: '4GB', '50%'), and the
        configuration locked, so no query can undo it."""
        if memory_limit is not None:
            try:
                self._run(f"SET memory_limit = '{memory_limit.replace(chr(39), '')}'")
            except duckdb.Error as e:
                raise ValueError(f"memory limit {memory_limit!r}: {e}") from None
        dirs = [Path(d).resolve() for d in allowed_dirs]
        dirs.append(Path(str(self.path) + ".tmp").resolve())
        listed = ", ".join("'" + (str(d) + "/").replace("'", "''") + "'" for d in dirs)
        self._run(f"SET allowed_directories = [{listed}]")
        self._run("SET enable_external_access = false")
        self._run("SET lock_configuration = true")

    def reader_cursor(self) -> duckdb.DuckDBPyConnection:
        """One more connection to the database for a query thread of its own."""
        return self.con.cursor()

    def close(self) -> None:
        try:
            self.reader.close()
            self.checkpoint()
        finally:
            self.con.close()

    def checkpoint(self) -> None:
        """Write the WAL into the database file, so it holds no more than since now."""
        self._run("CHECKPOINT")

    def _note(self) -> None:
        """Note the commit count beside the file (compared at the next start)."""
        tmp = self._mark.with_name(self._mark.name + ".tmp")
        tmp.write_text(f"{self.commits}\n")
        tmp.replace(self._mark)

    # -- writes (ingest thread only) -----------------------------------------------------
    def begin(self) -> None:
        self._run("BEGIN TRANSACTION")

    def commit(self) -> None:
        """Commit an ingest transaction, counted in the file and noted beside it, so a
        file that lost committed transactions (a torn WAL, a restored backup) shows."""
        self._run("UPDATE collector_state SET value = ? WHERE key = 'commits'",
                  [self.commits + 1])
        self._run("COMMIT")
        self.commits += 1
        self._note()

    def rollback(self) -> None:
        self._run("ROLLBACK")

    def machine_owner(self, machine: str) -> str | None:
        rows = self._run("SELECT customer_id FROM machines WHERE machine_id = ?", [machine])
        return rows[0][0] if rows else None

    def register_logs(self, rows: dict[tuple[str, str], float], now: float) -> None:
        """Keep the start time of each (machine, log key) replayed; the first one stays."""
        if rows:
            self._run("INSERT OR IGNORE INTO replayed_logs SELECT unnest(?), unnest(?), "
                      "unnest(?), to_timestamp(?)",
                      [[m for m, _ in rows], [k for _, k in rows], list(rows.values()), now])

    def replayed_logs(self, machine: str, keys: list[str]) -> list[tuple[str, float]]:
        """(key, start time) of those of ``keys`` the machine has replayed before."""
        if not keys:
            return []
        return [(k, float(t)) for k, t in self._run(
            "SELECT log_key, start_time FROM replayed_logs WHERE machine_id = ? "
            "AND list_contains(?, log_key) ORDER BY log_key", [machine, keys])]

    def upsert_operating(self, rows: list[tuple[str, str, wire.OperatingHour]],
                         now: float) -> None:
        """Store (customer, machine, operating hour) rows; a later report of the same
        (machine, source, hour) replaces the earlier one."""
        if not rows:
            return
        cols = {
            "customer_id": np.array([r[0] for r in rows], dtype=object),
            "machine_id": np.array([r[1] for r in rows], dtype=object),
            "source": np.array([r[2].source for r in rows], dtype=object),
            "hour": np.array([r[2].hour for r in rows], dtype=np.float64),
            "logged_s": np.array([r[2].logged_s for r in rows], dtype=np.float64),
            "engine_s": np.array([r[2].engine_s for r in rows], dtype=np.float64),
            "fuel_l": np.array([r[2].fuel_l for r in rows], dtype=np.float64),
        }
        self.con.register("_ops", cols)
        try:
            self._run("INSERT OR REPLACE INTO operating SELECT customer_id, machine_id, source, "
                      "to_timestamp(hour), logged_s, engine_s, fuel_l, to_timestamp(?) "
                      "FROM _ops", [now])
        finally:
            self.con.unregister("_ops")

    def upsert_machine(self, h: wire.Hello, now: float) -> None:
        """Register a machine from its hello; an existing row keeps its customer, first
        sighting and time zone (set by the office, not by the agent)."""
        self._run(
            "INSERT INTO machines (machine_id, customer_id, model, max_load, software, "
            "first_seen, last_seen) VALUES (?, ?, ?, ?, ?, to_timestamp(?), to_timestamp(?)) "
            "ON CONFLICT (machine_id) DO UPDATE SET model = excluded.model, "
            "max_load = excluded.max_load, software = excluded.software, "
            "last_seen = excluded.last_seen",
            [h.machine, h.customer, h.model, h.max_load, h.software, now, now])

    def set_machine_tz(self, machine: str, tz: str) -> None:
        """Set a registered machine's time zone (its days in the views); ValueError for
        an unknown zone or machine."""
        check_id(machine, "machine id")
        check_zone(tz)
        if not self._run("SELECT 1 FROM machines WHERE machine_id = ?", [machine]):
            raise ValueError(f"no machine {machine!r} in the registry (it registers with "
                             "its first hello)")
        self._run("UPDATE machines SET tz = ? WHERE machine_id = ?", [tz, machine])

    def set_machine_field(self, machine: str, field: str, value: str | None) -> None:
        """Set (or, with None or "", clear) one of a registered machine's office-kept
        fields (MACHINE_FIELDS); ValueError for an unknown field, a bad value or machine."""
        check_id(machine, "machine id")
        value = check_machine_field(field, value)
        if not self._run("SELECT 1 FROM machines WHERE machine_id = ?", [machine]):
            raise ValueError(f"no machine {machine!r} in the registry (it registers with "
                             "its first hello)")
        self._run(f"UPDATE machines SET {field} = ? WHERE machine_id = ?", [value, machine])

    def presence(self, customer: str, machine: str, online: bool, now: float) -> None:
        self._run("INSERT INTO presence VALUES (?, ?, ?, to_timestamp(?))",
                  [customer, machine, online, now])

    # -- reads -----------------------------------------------------------------------------
    def query(self, sql: str, max_rows: int = 10000,
              con: duckdb.DuckDBPyConnection | None = None,
              timeout: float | None = None) -> wire.SqlResult:
        """A read-only query on the reader connection, or ``con`` (safe beside the ingest
        thread), stopped after ``timeout`` seconds (None: never)."""
        try:
            with self.rows(sql, max_rows, con=con, count_for=0.0, timeout=timeout) as rows:
                return rows.result()
        except QueryError as e:
            return wire.SqlResult(wire.SCHEMA_VERSION, [], [], [], error=str(e))

    def rows(self, sql: str, max_rows: int | None = None,
             con: duckdb.DuckDBPyConnection | None = None, **kw: Any) -> Rows:
        """A read-only query (in a read-only transaction) on the reader connection, or on
        ``con`` (a worker's reader_cursor()), read in chunks (see Rows)."""
        return Rows(self.reader if con is None else con, sql, max_rows, read_only=True,
                    **kw)
