"""The on-board spool: durable, idempotent, bounded, one machine per spool."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from agent.spool import Spool, SpoolError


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
        "import sys\nfrom agent.spool import Spool\n"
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
    sp.close()
