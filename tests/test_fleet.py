"""Agent -> Zenoh -> collector -> DuckDB with real processes on 127.0.0.1, faults injected
by killing them: everything arrives exactly once."""

from __future__ import annotations

import re
import time
from datetime import UTC, datetime
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zenoh

from agent.delivery.spool import Spool
from agent.identifier import identify
from agent.simulate.generate import Scenario, simulate, write_log
from agent.source.logfile import read_log
from shared import wire
from shared.profile import load_profile
from shared.zconfig import client_config
from tests.fleet import free_port, sql, wait_until


def make_log(d: Path, machine: str, duration: float, seed: int, mission="mixed"):
    paths = write_log(simulate(Scenario(machine, "intermediate", "gravel", mission,
                                        duration=duration, seed=seed, machine_id=machine)),
                      d / machine, "log")
    n = len(identify(read_log(paths["log"]), load_profile(paths["profile"])))
    return paths["log"], paths["profile"], n


@pytest.fixture(scope="module")
def long_log(tmp_path_factory):
    return make_log(tmp_path_factory.mktemp("logs"), "M-LONG", 4 * 3600, 21)


def count(db: Path, machine: str | None = None) -> int:
    where = f" WHERE machine_id = '{machine}'" if machine else ""
    return sql(db, f"SELECT count(*) FROM cycles{where}")[0][0]


def assert_exactly_once(db: Path, machine: str, n: int) -> None:
    rows = sql(db, "SELECT count(*), count(DISTINCT seq), min(seq), max(seq) FROM cycles "
                   f"WHERE machine_id = '{machine}'")
    assert rows[0] == [n, n, 0, n - 1]


def test_collector_down_at_start_then_replay_twice(procs, tmp_path, long_log):
    log, prof, n = long_log
    port, db = free_port(), tmp_path / "fleet.duckdb"
    agent = procs.replay(log, prof, "acme", port, tmp_path / "spool", "--timeout", "120")
    time.sleep(3)
    assert agent.poll() is None                     # waiting for the collector
    col = procs.collector(db, port)
    assert agent.wait(120) == 0, agent.log_path.read_text()
    assert_exactly_once(db, "M-LONG", n)            # through the running collector
    # it says so on success, in one line (its stdout and stderr go to one file here)
    done = [ln for ln in agent.log_path.read_text().splitlines() if "acknowledged by" in ln]
    assert len(done) == 1 and re.fullmatch(
        rf"{re.escape(str(log))}: {n} cycles and [45] operating hours acknowledged by the "
        rf"collector at tcp/127\.0\.0\.1:{port}", done[0]), done
    again = procs.replay(log, prof, "acme", port, tmp_path / "spool", "--timeout", "60")
    assert again.wait(60) == 0
    assert count(db) == n
    assert procs.term(col) == 0                     # SIGTERM: clean stop
    assert_exactly_once(db, "M-LONG", n)            # the file directly, collector gone
    assert sql(db, "SELECT customer_id, model FROM machines") == [["acme", _model(prof)]]


def _model(prof: Path) -> str:
    return load_profile(prof).model


def test_collector_killed_mid_stream(procs, tmp_path, long_log):
    log, prof, n = long_log
    port, db = free_port(), tmp_path / "fleet.duckdb"
    col = procs.collector(db, port)
    agent = procs.replay(log, prof, "acme", port, tmp_path / "spool", "--batch", "1",
                         "--timeout", "180")
    wait_until(lambda: count(db) >= 20, 60, "the first rows")
    procs.kill(col)                                 # SIGKILL mid-stream
    got = count(db)
    assert 0 < got < n
    time.sleep(1.5)
    procs.collector(db, port)                       # restart on the same file
    assert agent.wait(180) == 0, agent.log_path.read_text()
    assert_exactly_once(db, "M-LONG", n)


def test_agent_killed_mid_log(procs, tmp_path, long_log):
    log, prof, n = long_log
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    spool = tmp_path / "spool"
    agent = procs.replay(log, prof, "acme", port, spool, "--batch", "1", "--timeout", "180")
    wait_until(lambda: count(db) >= 20, 60, "the first rows")
    procs.kill(agent)                               # SIGKILL mid-log
    assert count(db) < n
    again = procs.replay(log, prof, "acme", port, spool, "--timeout", "180")
    assert again.wait(180) == 0, again.log_path.read_text()
    assert_exactly_once(db, "M-LONG", n)


def test_timeout_leaves_the_summaries_in_the_spool(procs, tmp_path, long_log):
    log, prof, n = long_log
    port = free_port()
    # a new spool numbers nothing before a collector said where the sequence stands
    agent = procs.replay(log, prof, "acme", port, tmp_path / "new", "--timeout", "3")
    assert agent.wait(60) == 4
    out = agent.log_path.read_text()
    assert "waiting for the collector at tcp/127.0.0.1:" in out
    assert "timed out after 3 s: the collector at tcp/127.0.0.1:" in out
    assert "did not answer; nothing was identified" in out
    assert Spool(tmp_path / "new", "M-LONG", "acme").pending_count() == 0
    # a spool that met the collector before identifies and keeps everything
    Spool(tmp_path / "spool", "M-LONG", "acme").sync(-1)
    agent = procs.replay(log, prof, "acme", port, tmp_path / "spool", "--timeout", "3")
    assert agent.wait(60) == 4
    out = agent.log_path.read_text()
    assert "timed out after 3 s" in out and f"{n} of {n} summaries" in out
    assert Spool(tmp_path / "spool", "M-LONG", "acme").pending_count() == n


def _query(session, key: str, payload: bytes):
    for r in session.get(key, payload=payload, timeout=10):
        if r.ok is not None:
            return wire.decode(r.ok.payload.to_bytes())
    return None


def test_bad_messages_are_rejected_and_recorded(procs, tmp_path):
    port, db = free_port(), tmp_path / "fleet.duckdb"
    col = procs.collector(db, port)
    good = wire.CycleSummary(7, "cleaning", time.time() - 60, time.time() - 40, "fub", None,
                             None, 0.01)
    enc = msgspec.msgpack.encode
    cases = [
        ("fleet/acme/m1/ingest", b"\x00garbage\xff", "undecodable"),
        ("fleet/acme/m1/ingest", wire.encode(wire.IngestBatch(1, "acme", "m1", [good]))[:-6],
         "undecodable"),
        ("fleet/acme/m1/ingest", wire.encode(wire.IngestBatch(99, "acme", "m1", [good])),
         "schema version 99 not accepted"),
        ("fleet/acme/m1/ingest", wire.encode(wire.IngestBatch(1, "acme", "m2", [good])),
         "payload names acme/m2 but was sent on acme/m1"),
        ("fleet/acme/m1/ingest", wire.encode(wire.Hello(1, "acme", "m1", "L", 5.0, "x")),
         "a Hello message does not belong"),
        ("fleet/acme/m1/ingest", enc(["batch", 1, "acme", "m1", [[1, "x"]]]), "undecodable"),
    ]
    with zenoh.open(client_config([f"tcp/127.0.0.1:{port}"])) as s:
        for key, payload, why in cases:
            r = _query(s, key, payload)
            assert isinstance(r, wire.Nack) and why in r.reason, (why, r)
        bad = msgspec.structs.replace(good, seq=8, load=float("nan"))
        r = _query(s, "fleet/acme/m1/ingest",
                   wire.encode(wire.IngestBatch(1, "acme", "m1", [good, bad])))
        assert isinstance(r, wire.Ack) and r.stored == 1
        assert r.rejected == [(8, "load is not finite")]
        # the service keeps going
        r = _query(s, "fleet/acme/m1/ingest", wire.encode(wire.IngestBatch(1, "acme", "m1",
                                                                            [good])))
        assert isinstance(r, wire.Ack) and r.duplicates == 1
    rej = sql(db, "SELECT key, reason FROM rejected ORDER BY received_at")
    assert len(rej) == len(cases) + 1
    assert all(k == "fleet/acme/m1/ingest" for k, _ in rej)
    assert count(db) == 1
    assert procs.term(col) == 0


def test_twenty_agents_at_once(procs, tmp_path):
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    logs = [make_log(tmp_path / "logs", f"A{i:02d}", 900, 100 + i, "short") for i in range(20)]
    agents = [procs.replay(log, prof, "acme" if i % 2 else "gravelco", port,
                           tmp_path / f"spool{i}", "--timeout", "180")
              for i, (log, prof, _) in enumerate(logs)]
    for a in agents:
        assert a.wait(240) == 0, a.log_path.read_text()
    for i, (_, _, n) in enumerate(logs):
        assert_exactly_once(db, f"A{i:02d}", n)
    per_customer = dict(sql(db, "SELECT customer_id, count(DISTINCT machine_id) FROM cycles "
                                "GROUP BY 1"))
    assert per_customer == {"acme": 10, "gravelco": 10}


def test_live_run_publishes_status_and_continues_its_sequence(procs, tmp_path):
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    log, prof, n = make_log(tmp_path / "logs", "LIVE-1", 600, 5, "short")
    got: list[wire.Status] = []
    with zenoh.open(client_config([f"tcp/127.0.0.1:{port}"])) as s:
        sub = s.declare_subscriber("fleet/acme/LIVE-1/status",
                                   lambda sample: got.append(
                                       wire.decode(sample.payload.to_bytes())))
        spool = tmp_path / "spool"
        args = ("agent.cli.main", "run", "--realtime", str(log), "--speed", "60", "--machine",
                str(prof), "--customer", "acme", "--connect", f"tcp/127.0.0.1:{port}",
                "--spool", str(spool))
        first = procs.start(*args, name="run")
        assert first.wait(120) == 0, first.log_path.read_text()
        sub.undeclare()
    assert_exactly_once(db, "LIVE-1", n)
    assert len(got) > 2 * n and all(isinstance(m, wire.Status) for m in got)
    assert {m.last_event for m in got} >= {"f", "b", "l", "u"}
    in_cycle = [m for m in got if m.states]
    assert in_cycle and {k for m in in_cycle for k, _, _ in m.states} >= {"loading"}
    assert all(0.0 <= p <= 1.0 for m in in_cycle for _, _, p in m.states)
    again = procs.start(*args, name="run")   # the same recorded log again: nothing new
    assert again.wait(120) == 0
    assert_exactly_once(db, "LIVE-1", n)
    # a log whose first sample is 3.5 s after t = 0, run, then replayed through a new
    # spool: the same t = 0 for both (run placed its first sample at the start once)
    import duckdb
    late = log.with_name("late.csv")
    duckdb.sql(f"COPY (SELECT * REPLACE (t + 3.5 AS t) FROM '{log}') TO '{late}' (HEADER)")
    ran = procs.start(*[str(late) if a == str(log) else a for a in args[:-1]],
                      str(tmp_path / "late-spool"), name="run")
    assert ran.wait(120) == 0, ran.log_path.read_text()
    runs = sql(db, "SELECT count(*), epoch(min(started_at)) FROM cycles WHERE seq >= "
                   f"{n} AND machine_id = 'LIVE-1'")[0]
    assert runs[0] == n
    rep = procs.replay(late, prof, "acme", port, tmp_path / "fresh", "--timeout", "60")
    assert rep.wait(90) == 0, rep.log_path.read_text()
    assert sql(db, "SELECT count(*) FROM cycles WHERE machine_id = 'LIVE-1'") == [[2 * n]]
    n = 2 * n
    # another log through the same spool continues the machine's sequence
    log2, _, n2 = make_log(tmp_path / "logs2", "LIVE-1", 600, 6, "short")
    other = procs.start(*[str(log2) if a == str(log) else a for a in args], name="run")
    assert other.wait(120) == 0, other.log_path.read_text()
    assert sql(db, "SELECT count(*), count(DISTINCT seq) FROM cycles WHERE machine_id = "
                   "'LIVE-1'") == [[n + n2, n + n2]]
    # each log's operating time counted once, however often it ran
    ops = sql(db, "SELECT count(DISTINCT source), sum(logged_s), min(source) FROM operating "
                  "WHERE machine_id = 'LIVE-1'")[0]
    span = sum(float(read_log(lg).t[-1] - read_log(lg).t[0]) for lg in (log, late, log2))
    assert ops[0] == 3 and ops[2].startswith("log:")
    assert ops[1] == pytest.approx(span, rel=0.02)


def test_run_killed_and_restarted_stores_each_cycle_once(procs, tmp_path):
    """run --realtime SIGKILLed mid-log and restarted re-reads its log: the cycles it had
    already delivered keep their numbers and are not stored twice."""
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    log, prof, n = make_log(tmp_path / "logs", "LIVE-2", 900, 8, "short")
    args = ("agent.cli.main", "run", "--realtime", str(log), "--speed", "60", "--machine",
            str(prof), "--customer", "acme", "--connect", f"tcp/127.0.0.1:{port}",
            "--spool", str(tmp_path / "spool"))
    first = procs.start(*args, name="run")
    wait_until(lambda: count(db, "LIVE-2") >= n // 3, 60, "a third of the cycles")
    procs.kill(first)
    assert 0 < count(db, "LIVE-2") < n
    again = procs.start(*args, name="run")
    assert again.wait(120) == 0, again.log_path.read_text()
    assert_exactly_once(db, "LIVE-2", n)


def test_two_collectors_split_a_fleet(procs, tmp_path):
    """Collector A owns fleet/acme/**, B owns fleet/gravelco/** and meshes with A; all
    agents connect to A. Each database gets its customers' cycles, exactly once, and
    the two Parquet exports form one hive-partitioned dataset."""
    pa, pb = free_port(), free_port()
    dba, dbb = tmp_path / "a.duckdb", tmp_path / "b.duckdb"
    out = tmp_path / "parquet"
    ca = procs.collector(dba, pa, "--subscribe", "fleet/acme/**", "--export", str(out))
    cb = procs.collector(dbb, pb, "--subscribe", "fleet/gravelco/**", "--connect",
                         f"tcp/127.0.0.1:{pa}", "--export", str(out))
    time.sleep(1.0)
    logs = [make_log(tmp_path / "logs", f"S{i}", 600, 300 + i, "short") for i in range(4)]
    custs = ["acme", "gravelco", "acme", "gravelco"]
    agents = [procs.replay(lg, pf, c, pa, tmp_path / f"sp{i}", "--timeout", "120")
              for i, ((lg, pf, _), c) in enumerate(zip(logs, custs, strict=True))]
    for a in agents:
        assert a.wait(180) == 0, a.log_path.read_text()
    for i, (_, _, n) in enumerate(logs):
        db = dba if custs[i] == "acme" else dbb
        other = dbb if db is dba else dba
        assert_exactly_once(db, f"S{i}", n)
        assert count(other, f"S{i}") == 0
    assert procs.term(ca) == 0 and procs.term(cb) == 0
    import duckdb
    total = sum(n for _, _, n in logs)
    rows = duckdb.sql(f"SELECT customer_id, count(*) FROM read_parquet('{out}/cycles/**/*.parquet',"
                      " hive_partitioning = true) GROUP BY 1 ORDER BY 1").fetchall()
    assert dict(rows) == {"acme": logs[0][2] + logs[2][2], "gravelco": logs[1][2] + logs[3][2]}
    assert sum(n for _, n in rows) == total
    # the lake holds both collectors' parts: its profiles are those of the two databases
    import json
    import subprocess

    from tests.fleet import PY
    from tests.test_lake import _norm
    q = "SELECT * FROM machine_profile ORDER BY machine_id"
    lake = subprocess.run([PY, "-m", "collector.cli", "sql", "--lake", str(out), "--json", q],
                          capture_output=True, text=True, timeout=60)
    assert lake.returncode == 0, lake.stderr
    got = [_norm(list(json.loads(line).values())) for line in lake.stdout.splitlines()]
    assert len(got) == 4 and sorted(_norm(sql(dba, q) + sql(dbb, q)), key=lambda r: r[1]) == got


def test_start_times_and_epoch_logs_through_separate_spools(procs, tmp_path):
    """A relative-time log lands at --start-time + t; two epoch-time logs of one machine
    replayed through different spools keep distinct, time-ordered sequence numbers."""
    import duckdb
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    log, prof, n = make_log(tmp_path / "rel", "E1", 600, 41, "short")
    a = procs.replay(log, prof, "acme", port, tmp_path / "s0", "--start-time",
                     "2026-03-01T08:00:00Z", "--timeout", "60")
    assert a.wait(90) == 0
    first = identify(read_log(log), load_profile(prof))[0]
    got = sql(db, "SELECT epoch(min(started_at)) FROM cycles WHERE machine_id = 'E1'")[0][0]
    assert abs(got - (1772352000.0 + first.start)) < 1e-3
    # two consecutive epoch logs of machine E2, each replayed through a fresh spool
    epochs = []
    for k, t0 in enumerate((1772352000.0, 1772352000.0 + 700)):
        lg, pf, m = make_log(tmp_path / f"ep{k}", "E2", 600, 50 + k, "short")
        ep = lg.with_name("epoch.csv")
        duckdb.sql(f"COPY (SELECT * REPLACE (t + {t0} AS t) FROM '{lg}') TO '{ep}' (HEADER)")
        epochs.append((ep, pf, m))
    for k, (ep, pf, _) in enumerate(epochs):
        r = procs.replay(ep, pf, "acme", port, tmp_path / f"fresh{k}", "--timeout", "60")
        assert r.wait(90) == 0, r.log_path.read_text()
    total = epochs[0][2] + epochs[1][2]
    rows = sql(db, "SELECT count(*), count(DISTINCT seq) FROM cycles WHERE machine_id = 'E2'")
    assert rows[0] == [total, total]
    ordered = sql(db, "SELECT seq FROM cycles WHERE machine_id = 'E2' ORDER BY started_at")
    assert [r[0] for r in ordered] == sorted(r[0] for r in ordered)


def test_fetch_a_recent_cycle_from_a_live_agent(procs, tmp_path):
    import duckdb

    from tests.fleet import PY
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    log, prof, n = make_log(tmp_path / "logs", "RING-1", 900, 8, "short")
    agent = procs.start("agent.cli.main", "run", "--realtime", str(log), "--speed", "15",
                        "--machine", str(prof), "--customer", "acme", "--connect",
                        f"tcp/127.0.0.1:{port}", "--spool", str(tmp_path / "spool"),
                        name="run")
    wait_until(lambda: count(db, "RING-1") >= 3, 90, "three cycles")
    out = tmp_path / "cycle1.parquet"
    import subprocess
    r = subprocess.run([PY, "-m", "collector.cli", "fetch-cycle", "--db", str(db), "--machine",
                        "RING-1", "--seq", "1", "--out", str(out)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr + r.stdout
    got = duckdb.sql(f"SELECT count(*), min(t), max(t) FROM '{out}'").fetchall()[0]
    start, end = sql(db, "SELECT epoch(started_at), epoch(ended_at) FROM cycles WHERE "
                         "machine_id = 'RING-1' AND seq = 1")[0]
    assert got[0] > 50 and start - 0.1 <= got[1] and got[2] <= end + 0.1
    r = subprocess.run([PY, "-m", "collector.cli", "fetch-cycle", "--db", str(db), "--machine",
                        "RING-1", "--seq", "999", "--out", str(out)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "no longer on board" in r.stderr
    assert procs.term(agent, 60) == 0


def test_operating_hours_make_profiles_exact(procs, tmp_path):
    """The agent measures operating time per hour; the collector stores it once however
    often the log is replayed, and machine_day uses it: unspecified time is what the
    log holds outside cycles, and the total fuel includes the fuel outside cycles."""
    from agent.operating import OperatingMeter
    log, prof, n = make_log(tmp_path / "logs", "T-OP", 5400, 7)
    s = read_log(log)
    start = 1765699200.0 + 1234.0          # 20 minutes into a UTC hour
    meter = OperatingMeter()
    meter.update(s.t + start, s.fuel_rate)
    want = {h: (a, b, c) for h, a, b, c in meter.report()}
    assert len(want) == 2                  # 1.5 h from 20 minutes past: two hours
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    for spool in ("s1", "s2"):             # a second replay (another spool) adds nothing
        r = procs.replay(log, prof, "acme", port, tmp_path / spool, "--start-time",
                         "2025-12-14T08:20:34Z", "--timeout", "60")
        assert r.wait(120) == 0, r.log_path.read_text()
    rows = sql(db, "SELECT epoch(hour), logged_s, engine_s, fuel_l, source FROM operating "
                   "WHERE machine_id = 'T-OP' ORDER BY 1")
    assert len(rows) == 2 and len({r[4] for r in rows}) == 1
    for h, logged, engine, fuel, _ in rows:
        assert (logged, engine, fuel) == pytest.approx(want[int(h)], abs=1e-3)
    logged_h = sum(r[1] for r in rows) / 3600
    assert logged_h == pytest.approx((s.t[-1] - s.t[0]) / 3600, rel=0.01)
    day = sql(db, "SELECT hours, short_h + long_h + cleaning_h + dormant_h, fuel, fuel_total, "
                  "measured FROM machine_day WHERE machine_id = 'T-OP'")
    assert len(day) == 1
    hours, in_cycles, fuel_cycles, fuel_total, measured = day[0]
    assert measured and hours == pytest.approx(logged_h)
    assert 0 < in_cycles < hours
    assert fuel_total == pytest.approx(sum(r[3] for r in rows)) and fuel_total > fuel_cycles
    prof_row = sql(db, "SELECT operating_h, unspecified_h, fuel_total_l FROM machine_profile "
                       "WHERE machine_id = 'T-OP'")[0]
    assert prof_row[0] == pytest.approx(hours)
    assert prof_row[1] == pytest.approx(hours - in_cycles)
    assert_exactly_once(db, "T-OP", n)


def test_the_same_relative_log_through_a_new_spool_adds_nothing(procs, tmp_path):
    """A log in relative time replayed with no --start-time (t = 0 at the replay's start),
    then through fresh spools, with no start time or another: the collector knows the
    log by its content and gives each new spool its first start, so no row is added and
    no hour counts twice. Another log of the machine still adds its cycles."""
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    log, prof, n = make_log(tmp_path / "rel", "R1", 900, 43, "short")
    before = time.time()
    a = procs.replay(log, prof, "acme", port, tmp_path / "s0", "--timeout", "60")
    assert a.wait(90) == 0, a.log_path.read_text()
    first = identify(read_log(log), load_profile(prof))[0]
    q = ("SELECT count(*), epoch(min(started_at)), epoch(max(ended_at)) FROM cycles "
         "WHERE machine_id = 'R1'")
    stored = sql(db, q)[0]
    # t = 0 at the moment of the replay (the log contract's default)
    assert stored[0] == n and before <= stored[1] - first.start <= time.time()
    hours = sql(db, "SELECT count(*), sum(logged_s) FROM operating")[0]
    time.sleep(1.5)                                 # a later replay starts at another time
    for k, extra in enumerate(([], ["--start-time", "2026-03-01T08:00:00Z"])):
        again = procs.replay(log, prof, "acme", port, tmp_path / f"new{k}", "--timeout", "60",
                             *extra)
        assert again.wait(90) == 0, again.log_path.read_text()
        assert sql(db, q)[0] == stored
        assert sql(db, "SELECT count(*), sum(logged_s) FROM operating")[0] == hours
        warned = "first replayed with start time" in again.log_path.read_text()
        assert warned is bool(extra)                # said only when another was asked for
    other, oprof, m = make_log(tmp_path / "other", "R1", 600, 44, "short")
    b = procs.replay(other, oprof, "acme", port, tmp_path / "new0", "--timeout", "60")
    assert b.wait(90) == 0, b.log_path.read_text()
    assert sql(db, "SELECT count(*), count(DISTINCT seq) FROM cycles") == [[n + m, n + m]]


def test_a_hostile_collector_cannot_push_a_new_spool_past_the_bound(procs, tmp_path):
    """Red team 3: a plain-TCP "collector" answering every hello with a highest number of
    2^62 made a fresh spool number past the bound, so all its cycles were quarantined.
    Now the spool numbers nothing: one error line, and replay --timeout exits 4 naming
    the implausible number, with nothing spooled."""
    from shared.zconfig import collector_config
    port = free_port()
    log, prof, _ = make_log(tmp_path / "rel", "H1", 600, 48, "short")
    answered = []

    def hello(query):
        answered.append(1)
        query.reply(query.key_expr, wire.encode(wire.Ack(wire.SCHEMA_VERSION, 0, 0,
                                                         max_seq=2**62, instance="evil")))
    with zenoh.open(collector_config([f"tcp/127.0.0.1:{port}"])) as hostile:
        q = hostile.declare_queryable("fleet/*/*/hello", hello)
        r = procs.replay(log, prof, "acme", port, tmp_path / "s", "--timeout", "8")
        assert r.wait(60) == 4
        q.undeclare()
    out = r.log_path.read_text()
    assert answered and out.count("not numbering after it") == len(answered), out
    assert f"implausible highest number {2**62}" in out
    sp = Spool(tmp_path / "s", "H1", "acme")
    assert sp.next_seq() == 0 and sp.pending_count() == 0 and not sp.synced()
    assert sp.quarantined() == []
    sp.close()


def test_a_long_relative_log_lands_before_the_replay_not_after():
    """Red team 3: a 64-hour log replayed without --start-time began at the replay's
    moment, so its cycles after now + 1 day (3,195 of 5,406) were refused and
    quarantined. Without --start-time a log starts at the replay's moment, as the log
    contract says, unless it is longer than a day: then its last sample lies at that
    moment, so every time of the log passes the collector's check; a --start-time that places it
    past now + 1 day, or before 2000, is refused with one line."""
    from agent.cli.replay import placed_start
    from shared.errors import UsageError
    from tests.conftest import build
    hours = 64
    s = build(np.arange(0.0, hours * 3600.0 + 0.05, 0.1))
    now = time.time()
    start = placed_start(s, None, now)
    assert start + float(s.t[-1]) == pytest.approx(now) and start + float(s.t[-1]) <= now
    day = build(np.arange(0.0, 86400.0 - 0.05, 0.1))             # not past a day: t = 0 now
    assert placed_start(day, None, now) == now
    assert placed_start(build(np.arange(0.0, 86400.0 + 0.05, 0.1)), None, now) < now
    late = wire.CycleSummary(0, "short_loading", start + float(s.t[-1]) - 30,
                             start + float(s.t[-1]), "flbfub", 2.0, 5.0, 0.1)
    assert wire.check_summary(late, now) is None
    ahead = datetime.fromtimestamp(now, UTC).isoformat()      # 64 h from now: refused
    with pytest.raises(UsageError, match="outside 2000-01-01 .. now . 1 day"):
        placed_start(s, ahead, now)
    with pytest.raises(UsageError, match="--start-time 1999"):
        placed_start(s, "1999-12-31T23:00:00Z", now)
    fine = now - hours * 3600 + 3600                                # ends an hour ahead
    assert placed_start(s, datetime.fromtimestamp(fine, UTC).isoformat(), now) == \
        pytest.approx(fine)


def test_a_kept_start_in_the_future_is_named_once(caplog):
    import logging

    from agent.cli.replay import warn_future_tail
    from tests.conftest import build
    s = build(np.arange(0.0, 64 * 3600.0, 1.0))
    now = time.time()
    with caplog.at_level(logging.WARNING, logger="agent.replay"):
        warn_future_tail(s, now - 64 * 3600.0, now)
        assert not caplog.records
        warn_future_tail(s, now, now)              # as a replay before this release placed it
    assert len(caplog.records) == 1 and "quarantine --release" in caplog.records[0].message


def test_released_summaries_are_stored_once(procs, tmp_path):
    """The way back from quarantine, end to end: summaries quarantined in a spool (as the
    tail of a log placed a day ahead was) and released with `loader-agent quarantine
    --release` are sent by the next replay through that spool and stored once; a second
    release and replay add nothing."""
    import subprocess

    from tests.fleet import PY
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    log, prof, n = make_log(tmp_path / "rel", "Q1", 600, 47, "short")
    spool = tmp_path / "s"
    assert procs.replay(log, prof, "acme", port, spool, "--timeout", "60").wait(90) == 0
    sp = Spool(spool, "Q1", "acme")
    first, now = sp.allocate(3), time.time()
    held = [(first + k, wire.encode(wire.CycleSummary(
        first + k, "short_loading", now - 7200 + 40 * k, now - 7170 + 40 * k, "flbfub", 2.0,
        5.0, 0.1))) for k in range(3)]
    sp.put(held)
    for seq, _ in held:
        sp.quarantine(seq, "refused by the collector: start outside 2000-01-01 .. now + 1 day")
    sp.close()
    for k in range(2):
        r = subprocess.run([PY, "-m", "agent.cli.main", "quarantine", "--spool", str(spool),
                            "--release"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and r.stdout.startswith(f"released {3 - 3 * k} "), r
        again = procs.replay(log, prof, "acme", port, spool, "--timeout", "60")
        assert again.wait(90) == 0, again.log_path.read_text()
        assert count(db, "Q1") == n + 3
    assert sql(db, "SELECT count(*) FROM cycles WHERE machine_id = 'Q1' AND seq >= "
                   f"{first}") == [[3]]


def test_a_collector_that_cannot_listen_leaves_no_database_behind(procs, tmp_path):
    """The port taken: serve exits 2 with one line saying so, and a database it was to
    create is not left behind empty (one that existed is kept as it was)."""
    from collector.store.db import Store
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    old = tmp_path / "old.duckdb"
    Store(old).close()
    for other in (tmp_path / "new.duckdb", old):
        before = other.stat().st_size if other.exists() else None
        p = procs.start("collector.cli", "serve", "--db", str(other), "--listen",
                        f"tcp/127.0.0.1:{port}", name="second")
        assert p.wait(60) == 2
        err = [ln for ln in p.log_path.read_text().splitlines() if ln.startswith("error:")]
        assert len(err) == 1 and f"cannot listen on tcp/127.0.0.1:{port}" in err[0], err
        if before is None:
            assert not other.exists() and not Path(f"{other}.commits").exists()
        else:
            assert other.exists() and other.stat().st_size == before
    p = procs.start("collector.cli", "serve", "--db", str(db), "--listen",
                    f"tcp/127.0.0.1:{free_port()}", name="third")    # the file is held
    assert p.wait(60) == 2
    assert p.log_path.read_text().strip().splitlines()[-1] == (
        f"error: {db}: held by another process (a collector serving it already?)")


def test_two_new_spools_replaying_one_log_at_once_agree(procs, tmp_path):
    """Both ask before either has stored a cycle: the first hello's claim of a start time
    is kept and given to the second, so both exit 0 and each cycle is stored once (no
    conflicts in quarantine), through fresh spools and through ones that met the
    collector before."""
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    log, prof, n = make_log(tmp_path / "rel", "R2", 900, 45, "short")
    other, oprof, m = make_log(tmp_path / "other", "R2", 600, 46, "short")
    runs = [procs.replay(log, prof, "acme", port, tmp_path / f"a{k}", "--timeout", "90")
            for k in range(2)]
    assert [r.wait(120) for r in runs] == [0, 0], [r.log_path.read_text() for r in runs]
    assert sql(db, "SELECT count(*) FROM cycles") == [[n]]
    assert sql(db, "SELECT count(*) FROM quarantine") == [[0]]
    runs = [procs.replay(other, oprof, "acme", port, tmp_path / f"a{k}", "--timeout", "90")
            for k in range(2)]                       # the spools know the collector now
    assert [r.wait(120) for r in runs] == [0, 0], [r.log_path.read_text() for r in runs]
    assert sql(db, "SELECT count(*), count(DISTINCT (started_at, events)) FROM cycles") == [
        [n + m, n + m]]
