"""Mutual TLS with the fleet CA: only machines with a certificate of this fleet get in."""

from __future__ import annotations

import os
import subprocess
import sys

from tests.fleet import free_port, sql, wait_until
from tests.test_fleet import assert_exactly_once, make_log


def pki(*args):
    r = subprocess.run([sys.executable, "-m", "collector.cli", "pki", *args],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return r.stdout


def ask_collector(port, cred, key, payload):
    """The collector's positive replies to a query with TLS credentials ``cred``."""
    import zenoh

    from shared import wire
    from shared.zconfig import client_config
    with zenoh.open(client_config([f"tls/127.0.0.1:{port}"], cred)) as s:
        return [r for r in s.get(key, payload=wire.encode(payload), timeout=3)
                if r.ok is not None]


def test_mutual_tls(procs, tmp_path):
    good, evil = tmp_path / "pki", tmp_path / "evil"
    pki("init", "--dir", str(good))
    pki("issue", "--dir", str(good), "--customer", "acme", "--machine", "T1")
    pki("issue", "--dir", str(good), "--customer", "acme", "--machine", "T2", "--days", "10")
    pki("init", "--dir", str(evil))
    pki("issue", "--dir", str(evil), "--customer", "acme", "--machine", "T1")
    for f in ("ca.key", "collector.key", "machines/acme/T1.key"):
        assert os.stat(good / f).st_mode & 0o777 == 0o600
    port, db = free_port(), tmp_path / "fleet.duckdb"
    p = procs.collector(db, port, tls_dir=good)
    log, prof, n = make_log(tmp_path / "logs", "T1", 600, 3, "short")

    def replay(tls_dir, ep_proto="tls", spool="s", timeout="60"):
        args = ["agent.cli.main", "replay", str(log), "--machine", str(prof), "--customer",
                "acme", "--connect", f"{ep_proto}/127.0.0.1:{port}", "--spool",
                str(tmp_path / spool), "--timeout", timeout]
        if tls_dir:
            args += ["--tls-dir", str(tls_dir)]
        return procs.start(*args, name="agent")

    ok = replay(good)
    assert ok.wait(90) == 0, ok.log_path.read_text()
    # the collector warned of the certificate about to expire, and of no other
    warned = [x for x in p.log_path.read_text().splitlines() if "certificate" in x
              and "expires in" in x]
    assert len(warned) == 1 and "'acme/T2#" in warned[0], warned
    assert_exactly_once(db, "T1", n)                  # sql goes through TLS too
    for tls_dir, proto, spool in ((evil, "tls", "e1"), (None, "tcp", "e2"),
                                  (None, "tls", "e3")):
        bad = replay(tls_dir, proto, spool, "4")
        assert bad.wait(60) == 4, (tls_dir, proto, bad.log_path.read_text())
    assert sql(db, "SELECT count(*) FROM cycles")[0][0] == n
    pki("revoke", "--dir", str(good), "--customer", "acme", "--machine", "T1")
    gone = replay(good, spool="s")
    assert gone.wait(60) == 2 and "a revoked machine has none" in gone.log_path.read_text()


def test_tls_endpoint_needs_the_pki(tmp_path):
    r = subprocess.run([sys.executable, "-m", "collector.cli", "serve", "--db",
                        str(tmp_path / "x.duckdb"), "--listen", "tls/127.0.0.1:1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "needs --tls-dir" in r.stderr


def test_machines_use_only_their_own_keys(procs, tmp_path):
    """With the PKI's access control, machine T2 cannot write as T1, a machine of another
    customer receives nothing of acme's, and a revoked key (even a copy) is shut out, also
    after the machine is issued a new certificate."""
    import shutil
    import time

    import zenoh

    from shared import wire
    from shared.zconfig import client_config
    good = tmp_path / "pki"
    pki("init", "--dir", str(good))
    for c, m in (("acme", "T1"), ("acme", "T2"), ("rival", "R1")):
        pki("issue", "--dir", str(good), "--customer", c, "--machine", m)
    port, db = free_port(), tmp_path / "fleet.duckdb"

    def start():
        p = procs.collector(db, port, tls_dir=good)
        time.sleep(0.5)
        return p

    col = start()

    def tls(c, m, base=good):
        return (str(good / "ca.pem"), str(base / "machines" / c / f"{m}.pem"),
                str(base / "machines" / c / f"{m}.key"))

    now = time.time()
    batch = wire.IngestBatch(1, "acme", "T1", [wire.CycleSummary(
        0, "cleaning", now - 60, now - 30, "fub", None, None, 0.01)])

    def ask(cred, key, payload):
        return ask_collector(port, cred, key, payload)

    assert ask(tls("acme", "T2"), "fleet/acme/T1/ingest", batch) == []     # not T2's key
    other = wire.IngestBatch(1, "rival", "R1", batch.cycles)
    assert ask(tls("acme", "T1"), "fleet/rival/R1/ingest", other) == []    # nor another's
    seen = []
    with zenoh.open(client_config([f"tls/127.0.0.1:{port}"], tls("rival", "R1"))) as spy:
        spy.declare_subscriber("fleet/**", lambda s: seen.append(str(s.key_expr)))
        time.sleep(0.5)
        assert len(ask(tls("acme", "T1"), "fleet/acme/T1/ingest", batch)) == 1   # its own
        with zenoh.open(client_config([f"tls/127.0.0.1:{port}"], tls("acme", "T1"))) as t1:
            t1.put("fleet/acme/T1/status", b"x")
            time.sleep(0.5)
    assert seen == []                                   # rival saw nothing of acme
    assert sql(db, "SELECT count(*) FROM cycles")[0][0] == 1
    copy = tmp_path / "stolen"
    shutil.copytree(good / "machines", copy / "machines")
    pki("revoke", "--dir", str(good), "--customer", "acme", "--machine", "T1")
    assert procs.term(col) == 0
    col = start()                                       # revocation applies at restart
    assert ask(tls("acme", "T1", copy), "fleet/acme/T1/ingest", batch) == []
    assert len(ask(tls("acme", "T2"), "fleet/acme/T2/ingest",
                   wire.IngestBatch(1, "acme", "T2", batch.cycles))) == 1
    # T1 gets a new certificate (its key was stolen): the new one works, the copy of the
    # revoked one still does not, though both name acme/T1
    pki("issue", "--dir", str(good), "--customer", "acme", "--machine", "T1")
    assert procs.term(col) == 0
    start()
    assert ask(tls("acme", "T1", copy), "fleet/acme/T1/ingest", batch) == []
    # the control: the same request with T1's valid (new) certificate, in the same state,
    # is answered (an Ack: seq 0 is held already), so the empty answer above is a refusal,
    # not a collector that answers nobody
    same = ask(tls("acme", "T1"), "fleet/acme/T1/ingest", batch)
    assert len(same) == 1
    ack = wire.decode(same[0].ok.payload.to_bytes())
    assert isinstance(ack, wire.Ack) and (ack.stored, ack.duplicates) == (0, 1), ack
    again = wire.IngestBatch(1, "acme", "T1", [wire.CycleSummary(
        1, "cleaning", now - 20, now - 10, "fub", None, None, 0.01)])
    assert len(ask(tls("acme", "T1"), "fleet/acme/T1/ingest", again)) == 1


def test_certificate_expiry_is_reported(tmp_path):
    import datetime as dt

    from collector.access import pki as ca
    d = tmp_path / "pki"
    pki("init", "--dir", str(d))
    pki("issue", "--dir", str(d), "--customer", "acme", "--machine", "T1", "--days", "10")
    pki("issue", "--dir", str(d), "--customer", "acme", "--machine", "T2")
    now = dt.datetime.now(dt.UTC)
    assert ca.status(d)[0].name.startswith("acme/T1#")              # soonest first
    warned = ca.expiry_warnings(d, now)
    assert len(warned) == 1 and "'acme/T1#" in warned[0] and "expires in 10 days" in warned[0]
    later = ca.expiry_warnings(d, now + dt.timedelta(days=11))
    assert len(later) == 1 and "EXPIRED" in later[0]
    assert len(ca.expiry_warnings(d, now + dt.timedelta(days=4000))) == 4  # CA, collector, 2
    pki("revoke", "--dir", str(d), "--customer", "acme", "--machine", "T1")
    assert ca.expiry_warnings(d, now) == []          # a revoked machine is not in use

    def status(*extra):
        return subprocess.run([sys.executable, "-m", "collector.cli", "pki", "status", "--dir",
                               str(d), *extra], capture_output=True, text=True, timeout=60)
    r = status()
    assert r.returncode == 0 and "acme/T2" in r.stdout and "acme/T1" not in r.stdout
    r = status("--warn-days", "900")
    assert r.returncode == 1 and "expires soon" in r.stdout and "2 certificate(s)" in r.stderr
    r = status("--dir", str(tmp_path / "none"))
    assert r.returncode == 2 and "no fleet CA here" in r.stderr


def test_machines_issued_and_revoked_while_the_collector_runs(procs, tmp_path):
    """No restart: the collector notices the PKI change and applies it."""
    import time

    import zenoh

    from shared import wire
    good = tmp_path / "pki"
    pki("init", "--dir", str(good))
    pki("issue", "--dir", str(good), "--customer", "acme", "--machine", "T1")
    port, db = free_port(), tmp_path / "fleet.duckdb"
    col = procs.collector(db, port, "--pki-poll", "0.5", tls_dir=good)

    def tls(m):
        return (str(good / "ca.pem"), str(good / "machines" / "acme" / f"{m}.pem"),
                str(good / "machines" / "acme" / f"{m}.key"))

    def ingest(cred, m, seq):
        now = time.time()
        batch = wire.IngestBatch(1, "acme", m, [wire.CycleSummary(
            seq, "cleaning", now - 60, now - 30, "fub", None, None, 0.01)])
        try:
            return bool(ask_collector(port, cred, f"fleet/acme/{m}/ingest", batch))
        except zenoh.ZError:
            return False

    assert wait_until(lambda: ingest(tls("T1"), "T1", 0), 20, "T1 in")
    bad = good / "machines" / "acme" / "HALF.pem"     # a certificate still being written
    bad.write_text("-----BEGIN CERTIFICATE-----\nMIIB")
    wait_until(lambda: "cannot be read yet" in col.log_path.read_text(), 20, "the warning")
    assert col.poll() is None and ingest(tls("T1"), "T1", 0)     # it carries on
    bad.unlink()
    pki("issue", "--dir", str(good), "--customer", "acme", "--machine", "T3")
    assert wait_until(lambda: ingest(tls("T3"), "T3", 0), 30, "T3 admitted without restart")
    stolen = tmp_path / "stolen"
    stolen.mkdir()
    for f in ("T1.pem", "T1.key"):
        (stolen / f).write_bytes((good / "machines" / "acme" / f).read_bytes())
    pki("revoke", "--dir", str(good), "--customer", "acme", "--machine", "T1")
    copy = (str(good / "ca.pem"), str(stolen / "T1.pem"), str(stolen / "T1.key"))
    assert wait_until(lambda: not ingest(copy, "T1", 1), 30, "T1 shut out without restart")
    time.sleep(1.5)                                  # and it stays out
    assert not ingest(copy, "T1", 2)
    assert ingest(tls("T3"), "T3", 1)
    assert col.poll() is None
    rows = {tuple(r) for r in sql(db, "SELECT machine_id, seq FROM cycles")}
    # (T1, 1) may have got in before the collector noticed the revocation; (T1, 2) not
    assert {("T1", 0), ("T3", 0), ("T3", 1)} <= rows and ("T1", 2) not in rows
    assert "reopening the Zenoh session" in col.log_path.read_text()
    assert procs.term(col) == 0


def test_fetch_cycle_through_a_tls_collector(procs, tmp_path):
    """The office fetches a recent cycle's raw signals from a machine through the TLS
    collector: the agent answers on its own key, which the access control lets through
    (an answer on the query's wildcard key was dropped)."""
    import duckdb
    good = tmp_path / "pki"
    pki("init", "--dir", str(good))
    pki("issue", "--dir", str(good), "--customer", "acme", "--machine", "TR1")
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port, tls_dir=good)
    log, prof, _ = make_log(tmp_path / "logs", "TR1", 900, 8, "short")
    agent = procs.start("agent.cli.main", "run", "--realtime", str(log), "--speed", "15",
                        "--machine", str(prof), "--customer", "acme", "--connect",
                        f"tls/127.0.0.1:{port}", "--spool", str(tmp_path / "spool"),
                        "--tls-dir", str(good), name="run")
    wait_until(lambda: sql(db, "SELECT count(*) FROM cycles")[0][0] >= 3, 90, "three cycles")
    out = tmp_path / "c.parquet"
    r = subprocess.run([sys.executable, "-m", "collector.cli", "fetch-cycle", "--db", str(db),
                        "--machine", "TR1", "--seq", "1", "--out", str(out), "--timeout", "5"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr + r.stdout
    assert duckdb.sql(f"SELECT count(*) FROM '{out}'").fetchall()[0][0] > 50
    # without --db: the endpoint, the PKI and the customer given
    out2 = tmp_path / "c2.parquet"
    r = subprocess.run([sys.executable, "-m", "collector.cli", "fetch-cycle", "--connect",
                        f"tls/127.0.0.1:{port}", "--tls-dir", str(good), "--customer", "acme",
                        "--machine", "TR1", "--seq", "1", "--out", str(out2), "--timeout", "5"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr + r.stdout
    assert duckdb.sql(f"SELECT count(*) FROM '{out2}'").fetchall()[0][0] > 50
    assert procs.term(agent, 60) == 0
