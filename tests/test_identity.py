"""A cycle's identity at the collector: (machine, seq) for a number, (machine, start,
events) for the cycle itself. Duplicates add nothing, conflicts are kept aside."""

from __future__ import annotations

import json
import time

import pytest

from collector.store.db import Store, mark_path
from shared import wire

T0 = 1_765_700_000.0


def S(seq: int, start: float, events: str = "flbfub", load: float = 5.0):
    return wire.CycleSummary(seq, "short_loading", T0 + start, T0 + start + 30, events, 3.0,
                             load, 0.1)


@pytest.fixture
def st(tmp_path):
    s = Store(tmp_path / "f.duckdb")
    yield s
    s.close()


def put(st: Store, *summaries, machine: str = "m") -> list[str]:
    st.begin()
    out = st.insert_cycles([("c", machine, x) for x in summaries], time.time())
    st.commit()
    return out


def test_new_duplicate_and_conflict(st):
    assert put(st, S(0, 0), S(1, 40)) == ["new", "new"]
    # the same number and cycle; the same cycle under a new number (a new spool sent it);
    # a number that holds another cycle; a new cycle
    assert put(st, S(0, 0), S(7, 40), S(1, 80), S(2, 120)) == \
        ["duplicate", "duplicate", "conflict", "new"]
    rows = st._run("SELECT seq, epoch(started_at) - ? FROM cycles ORDER BY seq", [T0])
    assert rows == [(0, 0.0), (1, 40.0), (2, 120.0)]        # nothing overwritten
    q = st._run("SELECT seq, stored, received FROM quarantine")
    assert len(q) == 1 and q[0][0] == 1
    assert json.loads(q[0][1])["start"] == T0 + 40 and json.loads(q[0][2])["start"] == T0 + 80
    assert put(st, S(1, 80)) == ["conflict"]                 # sent again: kept once
    assert st._run("SELECT count(*) FROM quarantine") == [(1,)]


def test_identity_is_start_and_events_not_the_estimates(st):
    put(st, S(0, 0, load=5.0))
    assert put(st, S(0, 0, load=4.2)) == ["duplicate"]       # re-estimated: same cycle
    assert put(st, S(0, 0, events="flbfu")) == ["conflict"]  # another word: another cycle
    assert put(st, S(1, 0, events="flbfu")) == ["new"]


def test_repeats_within_one_batch(st):
    assert put(st, S(0, 0), S(0, 0), S(1, 0), S(0, 50)) == \
        ["new", "duplicate", "duplicate", "conflict"]
    assert st._run("SELECT count(*) FROM cycles") == [(1,)]
    assert st._run("SELECT count(*) FROM quarantine") == [(1,)]
    # the same number and start with another event word is another cycle: a conflict
    assert put(st, S(5, 500), S(5, 500, events="flbfu")) == ["new", "conflict"]
    assert st._run("SELECT count(*) FROM quarantine") == [(2,)]


def test_machines_are_separate(st):
    put(st, S(0, 0), machine="a")
    assert put(st, S(0, 0), machine="b") == ["new"]
    assert st.machine_seq("a") == 0 and st.machine_seq("x") == -1


def test_high_water_mark_counts_the_quarantine(st):
    put(st, S(0, 0), S(5, 40))
    put(st, S(5, 99))
    assert st.machine_seq("m") == 5
    assert st.missing("m", [(0, 9)]) == [(1, 4), (6, 9)]
    assert st.missing("m", [(0, 0), (5, 5)]) == []
    assert st.missing("m", [(3, 3), (7, 8)]) == [(3, 3), (7, 8)]
    assert st.missing("m", []) == []
    # overlapping and unordered ranges are merged first
    assert st.missing("m", [(4, 9), (0, 6), (2, 3), (9, 7)]) == [(1, 4), (6, 9)]


def test_a_file_with_fewer_commits_than_noted_is_reported(tmp_path):
    db = tmp_path / "f.duckdb"
    st = Store(db)
    for i in range(3):
        put(st, S(i, 40 * i))
    st.close()
    backup = db.read_bytes()
    st = Store(db)
    assert st.lost_commits == 0 and st.commits == 3
    put(st, S(3, 120))
    put(st, S(4, 160))
    st.close()
    db.write_bytes(backup)                  # restored from the backup
    st = Store(db)
    assert st.lost_commits == 2
    st.close()
    assert mark_path(db).read_text().split()[0] == "3"   # noted anew: reported once
    assert Store(db).lost_commits == 0


def test_a_resent_cycle_is_a_duplicate_after_a_restart(tmp_path):
    """Times are stored to the microsecond: a summary sent again to a restarted collector
    (its latest start read back from the file, rounded) is the same cycle, whatever
    digits its start has beyond the microsecond."""
    db = tmp_path / "f.duckdb"
    st = Store(db)
    put(st, S(0, 0), S(1, 40.1234562))
    st.close()
    st = Store(db)
    try:
        assert put(st, S(1, 40.1234562)) == ["duplicate"]
        assert st._run("SELECT count(*) FROM quarantine") == [(0,)]
    finally:
        st.close()


def test_a_cycle_beside_its_conflicting_old_number_is_stored(st):
    """A cycle the agent had quarantined (its number held another cycle here) and released
    under a new number, sent in one batch beside its old number again (a replay of its
    log): the old number is a conflict, and the new one must not count as a duplicate of
    it, which would leave the cycle stored nowhere."""
    put(st, S(0, 0))
    assert put(st, S(0, 300), S(9, 300)) == ["conflict", "new"]
    assert st._run("SELECT seq, epoch(started_at) - ? FROM cycles ORDER BY seq", [T0]) == [
        (0, 0.0), (9, 300.0)]
    assert put(st, S(0, 300), S(9, 300)) == ["duplicate", "duplicate"]   # held now
