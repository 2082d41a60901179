"""The cycles table's writes: exactly once per (machine, seq), conflicts quarantined."""

from __future__ import annotations

import math
from typing import Any

import msgspec
import numpy as np

from collector.store.base import Connected
from shared import wire

__all__ = ["CycleWrites", "Row"]

#: (customer, machine, summary): a cycle as the ingest writes it
Row = tuple[str, str, wire.CycleSummary]

#: s: a stored start may differ from the start as sent by the timestamp's rounding
#: (microseconds); a generous bound, since a look-up too many only costs time
_STORED_RESOLUTION = 1e-3


def _json(c: wire.CycleSummary) -> str:
    """A summary as a JSON object (the wire form is an array)."""
    return msgspec.json.encode(msgspec.structs.asdict(c)).decode()


def _batch_repeats(rows: list[Row]) -> tuple[list[str], list[int]]:
    """Per row, "new", or "duplicate"/"conflict" of an earlier row of the same batch
    (the same number, or the same cycle under another number); and per row, the row it
    repeats (itself when new)."""
    status, of = ["new"] * len(rows), list(range(len(rows)))
    seen: dict[tuple[Any, ...], int] = {}
    for i, (_, m, c) in enumerate(rows):
        for k in ((m, "seq", c.seq), (m, "cycle", c.start, c.events)):
            j = seen.setdefault(k, i)
            if j != i and status[i] == "new":
                same = rows[j][2].start == c.start and rows[j][2].events == c.events
                status[i], of[i] = ("duplicate" if same else "conflict"), j
    return status, of


class CycleWrites(Connected):
    """Inserting summaries into ``cycles`` (and ``quarantine``), and what the hello's
    answer needs: the highest number held and the numbers missing."""

    #: per machine, the latest cycle start held (epoch s): a cycle starting later
    #: cannot be held already, so most batches need no look-up by content
    _latest: dict[str, float]

    def insert_cycles(self, rows: list[Row], now: float) -> list[str]:
        """Insert (customer, machine, summary) rows. Per row: "new"; "duplicate" when the
        collector already holds that cycle (same machine, start and event word, under
        this or another number: a replay, a new spool sending it again); "conflict" when
        it holds another cycle under the same (machine, seq): the new one goes to the
        ``quarantine`` table beside the stored one, nothing is overwritten."""
        status, of = _batch_repeats(rows)
        cand = [i for i, st in enumerate(status) if st == "new"]
        conflicts = [i for i, st in enumerate(status) if st == "conflict"]
        if cand:
            conflicts += self._insert_new(rows, cand, status, now)
        for i in conflicts:
            self._quarantine(*rows[i], now)
        # the same cycle under another number than a row of the batch whose number held
        # another cycle (a cycle quarantined by the agent and sent again under a new
        # number, beside its old one): it is not held yet, so it is inserted on its own
        again = [i for i, st in enumerate(status) if st == "duplicate" and of[i] != i
                 and status[of[i]] == "conflict" and rows[of[i]][2].seq != rows[i][2].seq]
        if again:
            for i, st in zip(again, self.insert_cycles([rows[i] for i in again], now),
                             strict=True):
                status[i] = st
        return status

    def _insert_new(self, rows: list[Row], cand: list[int], status: list[str],
                    now: float) -> list[int]:
        """Insert the rows ``cand`` of ``rows``, marking in ``status`` those held already
        ("duplicate") or whose number holds another cycle ("conflict", returned)."""
        latest = self._latest_starts({rows[i][1] for i in cand})
        # starts are stored to the microsecond, so the latest read back may lie just
        # below the same start as sent: compare with a millisecond to spare
        old = [rows[i][2].start for i in cand
               if rows[i][2].start <= latest[rows[i][1]] + _STORED_RESOLUTION]
        self._register_batch([rows[i] for i in cand])
        try:
            dup = self._held_already(old) if old else set()
            put = self._run(
                "INSERT INTO cycles (customer_id, machine_id, seq, kind, started_at, "
                "ended_at, events, distance, load, fuel, edits, operator, received_at, "
                "load_sd) SELECT customer_id, machine_id, seq, kind, "
                "to_timestamp(start), to_timestamp(\"end\"), events, "
                "CASE WHEN isnan(distance) THEN NULL ELSE distance END, "
                "CASE WHEN isnan(load) THEN NULL ELSE load END, fuel, edits, operator, "
                "to_timestamp(?), CASE WHEN isnan(load_sd) THEN NULL ELSE load_sd END "
                "FROM _batch WHERE NOT list_contains(?, i) "
                "ON CONFLICT DO NOTHING RETURNING machine_id, seq",
                [now, sorted(dup)])
        finally:
            self.con.unregister("_batch")
        inserted = {(m, int(q)) for m, q in put}
        for i in cand:     # (a rolled-back batch leaves these high: only costs time)
            m, start = rows[i][1], rows[i][2].start
            if start > latest[m]:
                latest[m] = start
        conflicts = []
        for k, i in enumerate(cand):
            m, c = rows[i][1], rows[i][2]
            if k in dup:
                status[i] = "duplicate"
            elif (m, c.seq) not in inserted:     # the number holds another cycle
                status[i] = "conflict"
                conflicts.append(i)
        return conflicts

    def _held_already(self, old: list[float]) -> set[int]:
        """Rows of the registered batch whose cycle is held already (the same machine,
        start and events); zone maps keep the look-up to the span of ``old`` starts."""
        return {int(r[0]) for r in self._run(
            "SELECT b.i FROM _batch b JOIN (SELECT machine_id, started_at, "
            "events FROM cycles WHERE started_at BETWEEN to_timestamp(?) AND "
            "to_timestamp(?) AND machine_id IN (SELECT machine_id FROM _batch)) c "
            "ON c.machine_id = b.machine_id AND c.started_at = "
            "to_timestamp(b.start) AND c.events = b.events",
            [min(old), max(old)])}

    def _latest_starts(self, machines: set[str]) -> dict[str, float]:
        """The latest cycle start held per machine (-inf for none), cached."""
        need = sorted(machines - self._latest.keys())
        if need:
            got = dict(self._run("SELECT machine_id, max(epoch(started_at)) FROM cycles "
                                 "WHERE machine_id IN (SELECT unnest(?)) GROUP BY 1", [need]))
            for m in need:
                self._latest[m] = float(got[m]) if got.get(m) is not None else -math.inf
        return self._latest

    def _register_batch(self, rows: list[Row]) -> None:
        cols = {
            "i": np.arange(len(rows), dtype=np.int64),
            "customer_id": np.array([r[0] for r in rows], dtype=object),
            "machine_id": np.array([r[1] for r in rows], dtype=object),
            "seq": np.array([r[2].seq for r in rows], dtype=np.int64),
            "kind": np.array([r[2].kind for r in rows], dtype=object),
            "start": np.array([r[2].start for r in rows], dtype=np.float64),
            "end": np.array([r[2].end for r in rows], dtype=np.float64),
            "events": np.array([r[2].events for r in rows], dtype=object),
            "distance": np.array([np.nan if r[2].distance is None else r[2].distance
                                  for r in rows]),
            "load": np.array([np.nan if r[2].load is None else r[2].load for r in rows]),
            "fuel": np.array([r[2].fuel for r in rows], dtype=np.float64),
            "edits": np.array([r[2].edits for r in rows], dtype=np.int32),
            "operator": np.array([r[2].operator for r in rows], dtype=object),
            "load_sd": np.array([np.nan if r[2].load_sd is None else r[2].load_sd
                                 for r in rows]),
        }
        self.con.register("_batch", cols)

    def _quarantine(self, customer: str, machine: str, c: wire.CycleSummary,
                    now: float) -> None:
        """Keep a summary whose number holds another cycle, beside the stored one (both
        as JSON objects of the summary's fields)."""
        held = self._run("SELECT seq, kind, epoch(started_at), epoch(ended_at), events, "
                         "distance, load, fuel, edits, operator, load_sd FROM cycles "
                         "WHERE machine_id = ? AND seq = ?", [machine, c.seq])
        stored = _json(wire.CycleSummary(*held[0])) if held else None
        received = _json(c)
        self._run("INSERT INTO quarantine SELECT to_timestamp(?), ?, ?, ?, ?, ?, ?, ? "
                  "WHERE NOT EXISTS (SELECT 1 FROM quarantine WHERE machine_id = ? "
                  "AND seq = ? AND received = ?)",
                  [now, customer, machine, c.seq,
                   "a summary with this number arrived with other content", stored,
                   received, wire.encode(wire.IngestBatch(wire.SCHEMA_VERSION, customer,
                                                          machine, [c])),
                   machine, c.seq, received])

    def machine_seq(self, machine: str) -> int:
        """The highest seq held for the machine (cycles or quarantine), -1 for none."""
        rows = self._run("SELECT max(m) FROM (SELECT max(seq) AS m FROM cycles WHERE "
                         "machine_id = ? UNION ALL SELECT max(seq) FROM quarantine WHERE "
                         "machine_id = ?)", [machine, machine])
        return -1 if rows[0][0] is None else int(rows[0][0])

    def missing(self, machine: str, ranges: list[tuple[int, int]]) -> list[tuple[int, int]]:
        """Of the inclusive seq ranges, those the collector does not hold, as ranges."""
        merged: list[list[int]] = []
        for a, b in sorted(r for r in ranges if r[0] <= r[1]):   # overlaps merged first,
            if merged and a <= merged[-1][1] + 1:                 # so the work is linear
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        ranges = [(a, b) for a, b in merged]
        if not ranges:
            return []
        lo, hi = ranges[0][0], ranges[-1][1]
        have = np.array(sorted(r[0] for r in self._run(
            "SELECT seq FROM cycles WHERE machine_id = ? AND seq BETWEEN ? AND ? UNION "
            "SELECT seq FROM quarantine WHERE machine_id = ? AND seq BETWEEN ? AND ?",
            [machine, lo, hi, machine, lo, hi])), dtype=np.int64)
        out: list[tuple[int, int]] = []
        for a, b in ranges:
            i, j = np.searchsorted(have, a), np.searchsorted(have, b, "right")
            cur = a
            for h in have[i:j]:
                if h > cur:
                    out.append((cur, int(h) - 1))
                cur = int(h) + 1
            if cur <= b:
                out.append((cur, b))
        return out
