"""No cycle lost, none counted twice, with real processes on 127.0.0.1: a new spool for a
known machine, a number that holds another cycle, a collector restored from a backup, a
WAL cut short, an unreadable spool entry."""

from __future__ import annotations

import json
import shutil
import sqlite3
import time
from pathlib import Path

import pytest

from agent.delivery.service import log_key
from agent.delivery.spool import Spool
from agent.source.logfile import read_log
from tests.fleet import free_port, sql, wait_until
from tests.test_fleet import count, make_log

START = "2026-12-14T06:00:00Z"


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Two different 20-minute logs of one machine M, and one of machine R."""
    d = tmp_path_factory.mktemp("logs")
    a = make_log(d / "a", "M", 1200, 41, "short")
    b = make_log(d / "b", "M", 1200, 42, "short")
    r = make_log(d / "r", "R", 1800, 43, "short")
    return a, b, r


def _replay(procs, log, prof, port, spool, *extra):
    p = procs.replay(log, prof, "acme", port, spool, "--timeout", "120", *extra)
    p.wait(150)
    return p.returncode, p.log_path.read_text()


def _spooled_offline(procs, log, prof, port, spool: Path) -> Path:
    """A spool that met a collector before, holding a log identified while the collector
    is down (replay --timeout runs out)."""
    sp = Spool(spool, "M", "acme")
    sp.sync(-1)
    sp.close()
    assert _replay(procs, log, prof, port, spool, "--timeout", "3")[0] == 4
    return spool


def _seqs(db: Path, machine: str) -> list:
    return sql(db, f"SELECT count(*), count(DISTINCT seq), min(seq), max(seq), "
                   f"count(DISTINCT (started_at, events)) FROM cycles "
                   f"WHERE machine_id = '{machine}'")[0]


def test_a_new_spool_numbers_after_what_the_collector_holds(procs, tmp_path, logs):
    """The three-step story: log A through spool 1, a different log B of the same machine
    through a new spool 2, then A again (same start time) through a third spool."""
    (la, pa, na), (lb, _, nb), _ = logs
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    rc, out = _replay(procs, la, pa, port, tmp_path / "s1", "--start-time", START)
    assert rc == 0, out
    assert _seqs(db, "M") == [na, na, 0, na - 1, na]
    rc, out = _replay(procs, lb, pa, port, tmp_path / "s2")
    assert rc == 0, out
    assert "numbering from" not in out or f"numbering from {na}" in out
    assert _seqs(db, "M") == [na + nb, na + nb, 0, na + nb - 1, na + nb]
    rc, out = _replay(procs, la, pa, port, tmp_path / "s3", "--start-time", START)
    assert rc == 0, out                           # the same cycles again: nothing new
    assert count(db, "M") == na + nb
    assert sql(db, "SELECT count(*) FROM quarantine") == [[0]]


def test_a_number_holding_another_cycle_is_quarantined_not_dropped(procs, tmp_path, logs):
    """A spool that numbers from 0 for a machine the collector knows (an agent that
    skipped the hello's high-water mark): nothing is overwritten, nothing counted as a
    duplicate; both versions are kept and the replay fails, naming the numbers."""
    (la, pa, na), (lb, _, nb), _ = logs
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    assert _replay(procs, la, pa, port, tmp_path / "s1")[0] == 0
    before = sql(db, "SELECT seq, epoch(started_at), events FROM cycles ORDER BY seq")
    stale = Spool(tmp_path / "s2", "M", "acme")
    stale._db.execute("INSERT INTO meta VALUES ('synced', '1')")   # as if it had synced
    stale.register_log(log_key(Path(lb)), time.time(), 10**6)       # and numbered B from 0
    stale.close()
    rc, out = _replay(procs, lb, pa, port, tmp_path / "s2")
    assert rc == 5, out
    clash = min(na, nb)
    assert f"error: {clash} summaries could not be delivered and are quarantined" in out
    assert "seq 0: the collector holds another cycle under this number" in out
    # the stored cycles are untouched; B's cycles past A's numbers were stored
    assert sql(db, "SELECT seq, epoch(started_at), events FROM cycles WHERE seq < "
                   f"{clash} ORDER BY seq") == before[:clash]
    assert count(db, "M") == na + max(nb - na, 0)
    q = sql(db, "SELECT seq, stored, received FROM quarantine ORDER BY seq")
    assert [r[0] for r in q] == list(range(clash))
    for seq, stored, received in q:
        s, r = json.loads(stored), json.loads(received)
        assert s["seq"] == r["seq"] == seq
        assert (s["start"], s["events"]) == tuple(before[seq][1:])
        assert (r["start"], r["events"]) != (s["start"], s["events"])
    held = Spool(tmp_path / "s2", "M", "acme").quarantined()
    assert [s for s, _ in held] == list(range(clash))
    # the way back: released, the clashing cycles get numbers after the collector's
    # highest at the next hello; a replay of B again through that spool stores them, once
    import subprocess

    from tests.fleet import PY
    for k in range(2):
        r = subprocess.run([PY, "-m", "agent.cli.main", "quarantine", "--spool",
                            str(tmp_path / "s2"), "--release"], capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 0 and r.stdout.startswith(f"released {clash * (1 - k)} "), r
        rc, out = _replay(procs, lb, pa, port, tmp_path / "s2")
        assert rc == 0, out
        assert _seqs(db, "M")[::4] == [na + nb, na + nb]     # rows, distinct cycles
    assert Spool(tmp_path / "s2", "M", "acme").quarantined() == []


def test_a_collector_restored_from_a_backup_gets_the_lost_rows_again(procs, tmp_path, logs):
    """The collector is stopped, its file replaced by an older backup and restarted while
    a live agent keeps running: the agent sends again what the backup lacks."""
    (la, pa, na), _, (lr, pr, nr) = logs
    port, db = free_port(), tmp_path / "fleet.duckdb"
    col = procs.collector(db, port)
    assert _replay(procs, la, pa, port, tmp_path / "sa")[0] == 0
    assert procs.term(col) == 0
    backup = tmp_path / "backup.duckdb"
    shutil.copy(db, backup)
    procs.collector(db, port)
    run = procs.start("agent.cli.main", "run", "--realtime", str(lr), "--speed", "30",
                      "--machine", str(pr), "--customer", "acme", "--connect",
                      f"tcp/127.0.0.1:{port}", "--spool", str(tmp_path / "sr"), name="run")
    wait_until(lambda: count(db, "R") >= nr // 2, 90, "half of the live cycles")
    procs.term(procs.procs[-2])                   # the collector, not the agent
    assert run.poll() is None
    shutil.copy(backup, db)                      # the restore: R's rows are gone
    Path(str(db) + ".wal").unlink(missing_ok=True)
    col = procs.collector(db, port)
    assert run.wait(120) == 0, run.log_path.read_text()
    assert _seqs(db, "R") == [nr, nr, 0, nr - 1, nr]
    assert count(db, "M") == na
    assert "sending them again" in run.log_path.read_text()
    # the live agent's operating hours are back too, each hour once
    t = read_log(lr).t
    assert sql(db, "SELECT sum(logged_s) FROM operating WHERE machine_id = 'R'")[0][0] == \
        pytest.approx(float(t[-1] - t[0]), rel=0.02)
    wait_until(lambda: "fewer ingest transactions" in col.log_path.read_text(), 10,
               "the restored file to be reported")


def test_a_wal_cut_short_is_reported_and_refilled(procs, tmp_path, logs):
    (la, pa, na), _, _ = logs
    port, db = free_port(), tmp_path / "fleet.duckdb"
    col = procs.collector(db, port, "--checkpoint-every", "3600")
    assert _replay(procs, la, pa, port, tmp_path / "s1", "--batch", "5")[0] == 0
    procs.kill(col)                               # SIGKILL: everything lives in the WAL
    wal = Path(str(db) + ".wal")
    with wal.open("r+b") as f:
        f.truncate(wal.stat().st_size // 2)
    col = procs.collector(db, port)
    assert count(db, "M") < na
    assert "fewer ingest transactions" in col.log_path.read_text()
    rc, out = _replay(procs, la, pa, port, tmp_path / "s1")   # the same agent, later
    assert rc == 0, out
    assert _seqs(db, "M") == [na, na, 0, na - 1, na]


def test_the_collector_checkpoints_on_a_schedule(procs, tmp_path, logs):
    """With --checkpoint-every 1 the database file itself holds the rows within seconds:
    even a lost WAL loses nothing acknowledged."""
    (la, pa, na), _, _ = logs
    port, db = free_port(), tmp_path / "fleet.duckdb"
    col = procs.collector(db, port, "--checkpoint-every", "1")
    assert _replay(procs, la, pa, port, tmp_path / "s1")[0] == 0
    wal = Path(str(db) + ".wal")
    wait_until(lambda: not wal.exists() or wal.stat().st_size == 0, 10, "a checkpoint")
    procs.kill(col)
    wal.unlink(missing_ok=True)
    assert count(db, "M") == na


def test_an_unreadable_spool_entry_blocks_nothing(procs, tmp_path, logs):
    (la, pa, na), (lb, _, nb), _ = logs
    port, db = free_port(), tmp_path / "fleet.duckdb"
    spool = _spooled_offline(procs, la, pa, port, tmp_path / "s1")
    with sqlite3.connect(spool / "spool.sqlite3") as con:
        con.execute("UPDATE outbox SET payload = x'c1c1c1' WHERE seq = 3")
    procs.collector(db, port)
    rc, out = _replay(procs, lb, pa, port, spool)       # the next log of the machine
    assert rc == 5, out
    assert "error: 1 summaries could not be delivered" in out and "seq 3: unreadable" in out
    assert count(db, "M") == na - 1 + nb
    assert sql(db, "SELECT count(*) FROM cycles WHERE seq = 3") == [[0]]
    rc, out = _replay(procs, la, pa, port, spool)   # log A again identifies seq 3 anew
    assert rc == 0, out
    assert _seqs(db, "M") == [na + nb, na + nb, 0, na + nb - 1, na + nb]


def test_a_batch_the_collector_refuses_whole_is_taken_apart(procs, tmp_path, logs):
    """A readable summary too big for the collector (a 5 MB operator name) makes it refuse
    the whole batch: each summary is then sent alone, and only that one is quarantined."""
    import msgspec

    from shared import wire
    (la, pa, na), (lb, _, nb), _ = logs
    port, db = free_port(), tmp_path / "fleet.duckdb"
    spool = _spooled_offline(procs, la, pa, port, tmp_path / "s1")
    sp = Spool(spool, "M", "acme")
    seq, payload = sp.pending(1, after=4)[0]
    big = msgspec.structs.replace(msgspec.msgpack.decode(payload, type=wire.CycleSummary),
                                  operator="x" * (5 << 20))
    sp._db.execute("UPDATE outbox SET payload = ? WHERE seq = ?", (wire.encode(big), seq))
    sp.close()
    procs.collector(db, port)
    rc, out = _replay(procs, lb, pa, port, spool)
    assert rc == 5, out
    assert f"seq {seq}: refused: payload of" in out
    assert count(db, "M") == na - 1 + nb


def test_operating_hours_acknowledged_before_are_sent_to_a_new_collector(procs, tmp_path,
                                                                       logs):
    """Closed hours of a live run are reported once; a collector that lost them (a new
    instance) gets the retained ones again at the hello, each hour replacing itself."""
    (_, pa, _), _, _ = logs
    port, db = free_port(), tmp_path / "fleet.duckdb"
    sp = Spool(tmp_path / "s", "M", "acme")
    sp.sync(-1)
    H = 1_765_699_200
    sp.put_operating("run:1", [(H, 3600.0, 3000.0, 20.0), (H + 3600, 1800.0, 1700.0, 9.0)])
    sp.ack_operating(sp.pending_operating(10))       # acknowledged by an earlier collector
    sp.close()
    procs.collector(db, port)
    run = procs.start("agent.cli.main", "run", "--stdin", "--machine", str(pa), "--customer",
                      "acme", "--connect", f"tcp/127.0.0.1:{port}", "--spool",
                      str(tmp_path / "s"), name="run")
    assert run.wait(60) == 0, run.log_path.read_text()
    assert sql(db, "SELECT epoch(hour)::BIGINT, logged_s FROM operating ORDER BY hour") == \
        [[H, 3600.0], [H + 3600, 1800.0]]
