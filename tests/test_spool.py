"""The on-board spool: durable, idempotent, bounded, one machine per spool."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from agent.delivery.spool import Spool, SpoolError


def test_put_pending_ack_and_idempotence(tmp_path):
    sp = Spool(tmp_path, "M1", "acme")
    assert sp.put([(0, b"a"), (1, b"b"), (2, b"c")]) == 3
    assert sp.put([(1, b"b"), (3, b"d")]) == 1      # seq 1 already there
    assert [s for s, _ in sp.pending(10)] == [0, 1, 2, 3]
    sp.ack([0, 2])
    assert sp.pending(10) == [(1, b"b"), (3, b"d")]
    sp.close()
    again = Spool(tmp_path, "M1", "acme")            # survives a restart
    assert again.pending_count() == 2


def test_a_spool_belongs_to_one_machine(tmp_path):
    Spool(tmp_path, "M1", "acme").close()
    with pytest.raises(SpoolError, match="belongs to machine 'M1'"):
        Spool(tmp_path, "M2", "acme")


def test_replayed_logs_keep_their_numbers(tmp_path):
    sp = Spool(tmp_path, "M1", "acme")
    first, t0 = sp.register_log("log-a", 1000.0, block=500)
    assert (first, t0) == (0, 1000.0)
    # log b while log a is unfinished (a crash): b gets numbers after a's reserved block
    fb, _ = sp.register_log("log-b", 2000.0, block=100)
    assert fb == 500
    assert sp.register_log("log-a", 9999.0, block=500) == (0, 1000.0)   # same as before
    sp.finish_log("log-b", 40)
    assert sp.next_seq() == 540
    assert sp.allocate(3) == 540 and sp.next_seq() == 543


def test_bounded_drops_the_oldest(tmp_path):
    sp = Spool(tmp_path, "M1", "acme", max_rows=100)
    sp.put([(i, b"x") for i in range(150)])
    assert sp.pending_count() == 100 and sp.dropped() == 50
    assert sp.pending(1)[0][0] == 50


def test_sigkill_after_put_loses_nothing(tmp_path):
    """A child puts 1000 summaries one transaction at a time and is killed mid-way:
    every put that returned is there, and the file is consistent."""
    code = (
        "import sys\nfrom agent.delivery.spool import Spool\n"
        f"sp = Spool({str(tmp_path)!r}, 'M1', 'acme')\n"
        "for i in range(100000):\n"
        "    sp.put([(i, b'payload')])\n"
        "    print(i, flush=True)\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    last = -1
    for line in p.stdout:
        last = int(line)
        if last >= 300:
            os.kill(p.pid, signal.SIGKILL)
            break
    p.wait(10)
    sp = Spool(tmp_path, "M1", "acme")
    seqs = [s for s, _ in sp.pending(10**6)]
    assert seqs[: last + 1] == list(range(last + 1))


def test_operating_hours_wait_until_acknowledged_and_latest_wins(tmp_path):
    sp = Spool(tmp_path / "s", "m1", "acme")
    H = 1765699200
    sp.put_operating("log:a", [(H, 100.0, 90.0, 1.5), (H + 3600, 10.0, 10.0, 0.1)])
    sent = sp.pending_operating(10)
    assert [(r[0], r[1], r[2]) for r in sent] == [("log:a", H, 100.0), ("log:a", H + 3600, 10.0)]
    sp.put_operating("log:a", [(H + 3600, 3600.0, 3000.0, 20.0)])   # the hour went on
    sp.ack_operating(sent)              # the ack is for what was sent: the newer stays
    left = sp.pending_operating(10)
    assert [(r[1], r[2]) for r in left] == [(H + 3600, 3600.0)]
    sp.close()
    sp = Spool(tmp_path / "s", "m1", "acme")                        # durable
    assert sp.pending_operating(10) == left
    sp.ack_operating(left)
    assert sp.pending_operating(10) == []
    assert sp.resend_operating() == 2                # a collector that may have lost them
    assert [(r[1], r[2]) for r in sp.pending_operating(10)] == [(H, 100.0), (H + 3600, 3600.0)]
    sp.close()


def test_acknowledged_summaries_are_kept_for_resending(tmp_path):
    sp = Spool(tmp_path, "M1", "acme")
    sp.put([(i, b"s%d" % i) for i in range(10)])
    sp.ack([0, 1, 2, 3, 5, 6, 9])
    assert sp.pending_count() == 3 and [s for s, _ in sp.pending(10)] == [4, 7, 8]
    assert sp.acked_ranges() == [(0, 3), (5, 6), (9, 9)]
    assert sp.put([(2, b"again"), (10, b"s10")]) == 1    # a replay adds nothing it holds
    assert sp.resend([(2, 5), (9, 12)]) == 4              # 2, 3, 5 and 9; 4 is unsent
    assert [s for s, _ in sp.pending(20)] == [2, 3, 4, 5, 7, 8, 9, 10]
    assert sp.pending(1, after=4) == [(5, b"s5")]
    assert sp.acked_ranges() == [(0, 1), (6, 6)]


def test_retention_forgets_by_age_then_by_count(tmp_path, monkeypatch):
    import agent.delivery.spool as spool_mod
    sp = Spool(tmp_path, "M1", "acme", retain_days=1.0, retain_max=5)
    clock = [1_000_000.0]
    monkeypatch.setattr(spool_mod.time, "time", lambda: clock[0])
    sp.put([(i, b"x") for i in range(20)])
    sp.ack(list(range(8)))                     # trims at once: 5 newest acked kept
    assert sp.acked_ranges() == [(3, 7)]
    clock[0] += 10.0                           # inside _TRIM_EVERY: no trim yet
    sp.ack([8, 9])
    assert sp.acked_count() == 7
    clock[0] += 86400.0 + 31.0                 # a day later the old ones are past retention
    sp.ack([10])
    assert sp.acked_ranges() == [(10, 10)] and sp.pending_count() == 9


def test_registrations_are_reported_until_the_collector_has_them(tmp_path):
    """Every log in relative time the spool registers is sent to the collector until a
    batch carrying it is committed, oldest first, however many wait; an epoch-time log's
    start means nothing and is never sent. A spool from before keeps its logs, to send."""
    import sqlite3
    sp = Spool(tmp_path / "a", "M1", "acme")
    for k in range(20):
        sp.register_log(f"log{k}", 1.7e9 + k, block=10)
    sp.register_log("epoch", 0.0, block=10, first=123, report=False)
    first = sp.unreported_logs(16)
    assert first == [(f"log{k}", 1.7e9 + k) for k in range(16)]
    sp.logs_reported([k for k, _ in first])
    assert sp.unreported_logs(16) == [(f"log{k}", 1.7e9 + k) for k in range(16, 20)]
    sp.logs_reported(["log16", "log17", "log18", "log19"])
    assert sp.unreported_logs(16) == []
    sp.close()
    old = tmp_path / "old"
    old.mkdir()
    with sqlite3.connect(old / "spool.sqlite3") as con:          # a spool of the release before
        con.execute("CREATE TABLE logs (log_key TEXT PRIMARY KEY, first_seq INTEGER NOT NULL,"
                    " start_time REAL NOT NULL, n_cycles INTEGER)")
        con.execute("INSERT INTO logs VALUES ('was', 0, 1.7e9, 5)")
    again = Spool(old, "M1", "acme")
    assert again.unreported_logs(16) == [("was", 1.7e9)] and again.has_log("was")
    again.close()


def test_a_new_spool_numbers_after_the_collector(tmp_path):
    sp = Spool(tmp_path, "M1", "acme")
    assert not sp.synced()
    assert sp.sync(41) and sp.synced() and sp.next_seq() == 42
    assert sp.allocate(2) == 42
    assert not sp.sync(10) and sp.next_seq() == 44       # never moves back
    first, _ = sp.register_log("log-a", 0.0, block=100)
    assert first == 44
    assert sp.sync(500)                                   # a reservation is given up
    sp.finish_log("log-a", 3)
    assert sp.next_seq() == 501
    sp.close()
    assert Spool(tmp_path, "M1", "acme").synced()         # durable
    edge = Spool(tmp_path / "edge", "M1", "acme")
    assert edge.allocate(43) == 0 and edge.next_seq() == 43
    assert edge.sync(43) and edge.next_seq() == 44         # it holds 43: 44 is next
    assert not edge.sync(43) and edge.next_seq() == 44
    edge.close()


def test_quarantine_takes_a_summary_out_of_the_way(tmp_path):
    sp = Spool(tmp_path, "M1", "acme")
    sp.put([(0, b"a"), (1, b"b"), (2, b"c")])
    sp.quarantine(1, "unreadable")
    assert [s for s, _ in sp.pending(10)] == [0, 2] and sp.pending_count() == 2
    assert sp.quarantined() == [(1, "unreadable")]
    sp.close()
    assert Spool(tmp_path, "M1", "acme").quarantined() == [(1, "unreadable")]


def test_durability_settings_are_pinned(tmp_path):
    """WAL with synchronous=FULL: a commit (a put, an acknowledgement) is on disk when it
    returns. NORMAL or OFF would lose acknowledged state at a power cut."""
    sp = Spool(tmp_path, "M1", "acme")
    assert sp._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert sp._db.execute("PRAGMA synchronous").fetchone()[0] == 2     # FULL


def test_a_spool_written_before_retention_still_opens(tmp_path):
    import sqlite3
    con = sqlite3.connect(tmp_path / "spool.sqlite3")
    con.executescript(
        "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);"
        "CREATE TABLE outbox (seq INTEGER PRIMARY KEY, payload BLOB NOT NULL, "
        "created REAL NOT NULL);"
        "INSERT INTO meta VALUES ('machine', 'M1'), ('customer', 'acme'), "
        "('next_seq', '2'), ('dropped', '0');"
        "INSERT INTO outbox VALUES (0, x'01', 1.0), (1, x'02', 1.0);")
    con.close()
    sp = Spool(tmp_path, "M1", "acme")
    assert sp.pending(10) == [(0, b"\x01"), (1, b"\x02")] and not sp.synced()
    sp.ack([0])
    assert sp.acked_ranges() == [(0, 0)] and sp.next_seq() == 2


def test_a_hostile_collectors_huge_number_moves_nothing(tmp_path, caplog):
    """Red team 3: a plain-TCP "collector" answering a highest number of 2^62 made a
    fresh spool number past the bound, so every cycle was quarantined. A claim past
    SEQ_SYNC_MAX moves nothing and leaves a new spool unsynced (one error line); the
    uplink does not report it synced, so replay numbers nothing. A spool synced before
    keeps its numbering."""
    import logging

    from agent.delivery.uplink import Uplink
    from shared import seqnum, wire

    class Link:
        def __init__(self, max_seq):
            self.max_seq = max_seq

        def hello(self, msg):
            return wire.Ack(wire.SCHEMA_VERSION, 0, 0, max_seq=self.max_seq, instance="i")

    hello = wire.Hello(wire.SCHEMA_VERSION, "acme", "M1", "L", 5.0, "x")
    sp = Spool(tmp_path / "new", "M1", "acme")
    up = Uplink(sp, ["tcp/127.0.0.1:1"], hello)
    up.link = Link(2**62)
    with caplog.at_level(logging.ERROR, logger="agent.spool"):
        assert up._hello()
    assert not up.synced.is_set() and not sp.synced() and sp.next_seq() == 0
    assert up.implausible_max == 2**62
    assert [r.message for r in caplog.records if "2^62" in r.message or
            str(2**62) in r.message] and len(caplog.records) == 1
    up.link = Link(seqnum.SEQ_SYNC_MAX)                   # the bound itself is followed
    assert up._hello() and up.synced.is_set() and sp.next_seq() == seqnum.SEQ_SYNC_MAX + 1
    assert up.implausible_max is None
    old = Spool(tmp_path / "old", "M1", "acme")
    old.sync(41)
    assert not old.sync(2**62) and old.next_seq() == 42 and old.synced()
    with pytest.raises(SpoolError, match="sequence bound"):
        old.register_log("huge", 0.0, block=2**53)
    assert old.next_seq() == 42


def test_quarantine_has_a_way_back(tmp_path, capsys):
    """Red team 3: quarantine had no way back. `loader-agent quarantine` lists a spool's
    quarantined summaries with whether each would pass now; --release puts those back in
    the outbox, unsent, once: a second release adds nothing. One whose number was the
    trouble (held by another cycle at the collector, used again in the outbox) gets a
    new number after the uplink's next hello, so after the collector's highest. One
    still a day ahead and one unreadable stay."""
    import time

    from agent.cli.main import main
    from agent.delivery.quarantine import CONFLICT
    from shared import wire
    now = time.time()

    def summary(seq, start):
        return wire.encode(wire.CycleSummary(seq, "short_loading", start, start + 30,
                                             "flbfub", 2.0, 5.0, 0.1))
    sp = Spool(tmp_path, "M1", "acme")
    sp.put([(0, summary(0, now - 600)), (1, summary(1, now + 3 * 86400)), (2, b"\xc1"),
            (3, summary(3, now - 500)), (4, summary(4, now - 400)), (5, summary(5, now - 300))])
    for seq in (0, 1, 2, 3):
        sp.quarantine(seq, "refused by the collector: start outside 2000-01-01 .. now + 1 day")
    sp.quarantine(5, f"{CONFLICT} (both kept in its quarantine table)")
    sp.put([(3, summary(3, now - 450))])           # the number was used again meanwhile
    sp.ack([4])
    assert [s for s, _ in sp.pending(10)] == [3]
    sp.close()
    assert main(["quarantine", "--spool", str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "seq\tquarantined_at\tnow\treason" and len(out) == 7
    assert [ln.split("\t")[2][:8] for ln in out[1:6]] == [
        "passes", "start 17", "unreadab", "passes", "passes u"]
    assert out[-1].startswith("5 quarantined") and " 3 would" in out[-1]
    assert main(["quarantine", "--spool", str(tmp_path), "--release"]) == 0
    said = capsys.readouterr().out
    assert said.startswith("released 3 summaries") and "2 get a new number" in said, said
    assert "2 stay: seq 1: start" in said and "seq 2: unreadable" in said
    sp = Spool(tmp_path, "M1", "acme")
    assert [s for s, _ in sp.pending(10)] == [0, 3] and sp.released_count() == 2
    assert sorted(q for q, _ in sp.quarantined()) == [1, 2]
    sp.sync(10)                   # the uplink's next hello: numbered after the collector's
    assert sp.number_released() == 2 and sp.number_released() == 0
    got = dict(sp.pending(10))
    assert sorted(got) == [0, 3, 11, 12] and sp.next_seq() == 13
    assert [msgspec_seq(got[k]) for k in (11, 12)] == [11, 12]     # renumbered inside too
    sp.close()
    assert main(["quarantine", "--spool", str(tmp_path), "--release"]) == 0
    assert capsys.readouterr().out.startswith("released 0 summaries")
    sp = Spool(tmp_path, "M1", "acme")
    assert sorted(dict(sp.pending(10))) == [0, 3, 11, 12]
    assert sp.acked_ranges() == [(4, 5)]        # 5, renumbered, stays taken for replays
    sp.close()
    assert main(["quarantine", "--spool", str(tmp_path / "none")]) == 2
    assert capsys.readouterr().err.startswith("error: ") and not (tmp_path / "none").exists()


def msgspec_seq(payload: bytes) -> int:
    import msgspec

    from shared import wire
    return msgspec.msgpack.decode(payload, type=wire.CycleSummary).seq
