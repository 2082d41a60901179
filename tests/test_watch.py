"""``fleet-collector watch``: the machines' live status as it arrives, through a running
collector, from a real ``loader-agent run``; the lines and JSON it prints; bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from collector.live import watch as w
from shared import wire
from tests.fleet import PY, free_port, wait_until
from tests.test_fleet import make_log


def _status(**kw) -> wire.Status:
    base = dict(v=wire.SCHEMA_VERSION, machine="m1", t=1_767_000_000.25, last_event="b",
                last_event_t=1_767_000_000.05, in_cycle_since=1_766_999_990.0,
                states=[("short_loading", 3, 0.5), ("long_loading", 2, 0.75),
                        ("short_loading", 1, 0.25)])
    base.update(kw)
    return wire.Status(**base)


def test_a_status_line_and_its_json():
    e = w.status_event("fleet/acme/m1/status", wire.encode(_status()))
    assert (e.customer, e.machine, e.kind) == ("acme", "m1", "status")
    # each kind once, at its most advanced match, the most advanced first
    assert w.line(e) == ("2025-12-29T09:20:00.250Z  acme/m1  long_loading 75%, "
                         "short_loading 50%  last b 0.2 s ago  in cycle since "
                         "09:19:50.000Z (10.2 s)")
    j = json.loads(w.as_json(e))
    assert j["type"] == "status" and j["customer"] == "acme" and j["last_event"] == "b"
    assert j["states"][0] == {"kind": "short_loading", "state": 3, "progress": 0.5}
    idle = w.status_event("fleet/acme/m1/status", wire.encode(_status(
        states=[], in_cycle_since=None, last_event=None, last_event_t=None)))
    assert w.line(idle).endswith("acme/m1  idle  no event yet  no cycle")
    p = w.presence_event("fleet/acme/m1/alive", False, now=1_767_000_000.0)
    assert w.line(p) == "2025-12-29T09:20:00.000Z  acme/m1  offline"
    assert json.loads(w.as_json(p))["online"] is False


def test_what_is_not_a_status_is_refused():
    for key, payload in (("fleet/acme/m1/status", b"\x00junk"),
                         ("fleet/acme/m1/status", wire.encode(wire.SqlQuery(1, "SELECT 1"))),
                         ("fleet/acme/*/status", wire.encode(_status()))):
        with pytest.raises(wire.WireError):
            w.status_event(key, payload)


def _watch(db: Path, tmp: Path, *args: str) -> tuple[subprocess.Popen, Path, Path]:
    out, err = tmp / f"watch-{time.monotonic_ns()}.out", tmp / f"watch-{time.monotonic_ns()}.err"
    p = subprocess.Popen([PY, "-m", "collector.cli", "watch", "--db", str(db), *args],
                         stdout=out.open("wb"), stderr=err.open("wb"),
                         stdin=subprocess.DEVNULL)
    wait_until(lambda: "watching" in err.read_text() or p.poll() is not None, 30,
               "the watch to subscribe")
    assert p.poll() is None, err.read_text()
    return p, out, err


def test_watch_a_live_run_end_to_end(procs, tmp_path):
    """A real collector and a real `loader-agent run --realtime`: the JSON watch sees the
    machine come online and its statuses as they are published, stopping at --count;
    the text watch of its customer prints lines; another customer's sees nothing."""
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port)
    log, prof, _ = make_log(tmp_path / "logs", "LIVE-W", 300, 5, "short")
    watchers = []
    try:
        js, js_out, js_err = _watch(db, tmp_path, "--json", "--count", "12",
                                    "--duration", "120")
        watchers.append(js)
        tx, tx_out, _ = _watch(db, tmp_path, "--customer", "acme", "--count", "3",
                               "--duration", "120")
        watchers.append(tx)
        other, other_out, _ = _watch(db, tmp_path, "--customer", "beta", "--duration", "8")
        watchers.append(other)
        run = procs.start("agent.cli.main", "run", "--realtime", str(log), "--speed", "30",
                          "--machine", str(prof), "--customer", "acme", "--connect",
                          f"tcp/127.0.0.1:{port}", "--spool", str(tmp_path / "spool"),
                          name="run")
        assert js.wait(120) == 0, js_err.read_text()
        assert tx.wait(60) == 0
        assert other.wait(60) == 0
        procs.term(run, 60)
    finally:
        for p in watchers:
            if p.poll() is None:
                os.kill(p.pid, signal.SIGKILL)
                p.wait(10)
    rows = [json.loads(x) for x in js_out.read_text().splitlines()]
    statuses = [r for r in rows if r["type"] == "status"]
    assert len(statuses) == 12
    assert {(r["customer"], r["machine"]) for r in rows} == {("acme", "LIVE-W")}
    assert any(r["type"] == "presence" and r["online"] for r in rows)   # it came online
    assert {r["last_event"] for r in statuses} <= set("abdflu") | {None}
    ts = [r["t"] for r in statuses]
    assert ts == sorted(ts) and abs(ts[-1] - time.time()) < 600
    assert all(0 <= s["progress"] <= 1 for r in statuses for s in r["states"])
    lines = tx_out.read_text().splitlines()
    status_lines = [ln for ln in lines if not ln.endswith(("online", "offline"))]
    assert len(status_lines) == 3
    assert all("  acme/LIVE-W  " in ln for ln in lines)
    assert other_out.read_text() == ""


def test_watch_without_a_running_collector_is_one_line_exit_2(tmp_path):
    db = tmp_path / "fleet.duckdb"
    for args, msg in ((["--db", str(db)], "no such database"),
                      (["--db", "{db}"], "no running collector holds it"),
                      (["--db", "{db}", "--count", "0"], "--count '0': expected"),
                      (["--db", "{db}", "--customer", "Bad Id"], "customer")):
        if "{db}" in args:
            db.write_bytes(b"")
        r = subprocess.run([PY, "-m", "collector.cli", "watch",
                            *[a.replace("{db}", str(db)) for a in args]],
                           capture_output=True, text=True, timeout=60,
                           stdin=subprocess.DEVNULL)
        assert r.returncode == 2, (args, r.stderr)
        assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: ") \
            and msg in r.stderr, (args, r.stderr)


def test_a_collector_gone_is_one_line_exit_2(tmp_path):
    """A sidecar left by a collector that died: the endpoint refuses, said at once."""
    db = tmp_path / "fleet.duckdb"
    db.write_bytes(b"")
    Path(str(db) + ".collector.json").write_text(json.dumps(
        {"listen": [f"tcp/127.0.0.1:{free_port()}"], "sql_key": "x", "tls_dir": None}))
    r = subprocess.run([PY, "-m", "collector.cli", "watch", "--db", str(db)],
                       capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 2 and "error: cannot reach the collector at tcp/127.0.0.1:" \
        in r.stderr, r.stderr


def test_watch_through_a_tls_collector(procs, tmp_path):
    """With mutual TLS: the watch speaks it with the collector's own certificate (as
    `sql` does), which the access control lets see every machine's status."""
    from tests.test_security import pki
    good = tmp_path / "pki"
    pki("init", "--dir", str(good))
    pki("issue", "--dir", str(good), "--customer", "acme", "--machine", "TW1")
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port, tls_dir=good)
    log, prof, _ = make_log(tmp_path / "logs", "TW1", 300, 8, "short")
    js, out, err = _watch(db, tmp_path, "--json", "--count", "3", "--duration", "40")
    try:
        run = procs.start("agent.cli.main", "run", "--realtime", str(log), "--speed", "30",
                          "--machine", str(prof), "--customer", "acme", "--connect",
                          f"tls/127.0.0.1:{port}", "--spool", str(tmp_path / "spool"),
                          "--tls-dir", str(good), name="run")
        assert js.wait(100) == 0, err.read_text()
        procs.term(run, 60)
    finally:
        if js.poll() is None:
            os.kill(js.pid, signal.SIGKILL)
            js.wait(10)
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert [r["machine"] for r in rows if r["type"] == "status"] == ["TW1"] * 3
    assert "tls/127.0.0.1:" in err.read_text()
