"""Mutual TLS with the fleet CA: only machines with a certificate of this fleet get in."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tests.fleet import Procs, free_port, sql, wait_until
from tests.test_fleet import assert_exactly_once, make_log


def pki(*args):
    r = subprocess.run([sys.executable, "-m", "collector.cli", "pki", *args],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return r.stdout


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path)
    yield p
    p.cleanup()


def test_mutual_tls(procs, tmp_path):
    good, evil = tmp_path / "pki", tmp_path / "evil"
    pki("init", "--dir", str(good))
    pki("issue", "--dir", str(good), "--customer", "acme", "--machine", "T1")
    pki("issue", "--dir", str(good), "--customer", "acme", "--machine", "T2")
    pki("init", "--dir", str(evil))
    pki("issue", "--dir", str(evil), "--customer", "acme", "--machine", "T1")
    for f in ("ca.key", "collector.key", "machines/acme/T1.key"):
        assert os.stat(good / f).st_mode & 0o777 == 0o600
    port, db = free_port(), tmp_path / "fleet.duckdb"
    p = procs.start("collector.cli", "serve", "--db", str(db), "--listen",
                    f"tls/127.0.0.1:{port}", "--tls-dir", str(good), name="collector")
    wait_until(lambda: (tmp_path / "fleet.duckdb.collector.json").exists() or p.poll(), 20,
               "the collector")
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
