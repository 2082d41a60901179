"""Red-team attacks on a running collector, kept as regressions (real processes, real
Zenoh sessions on loopback): the SQL face's walls, limits and identities, and the
transport's limits before authentication."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from shared import wire
from shared.zconfig import client_config
from tests.fleet import free_port, wait_until
from tests.test_security import ask_collector, pki


def sql(db: Path, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "collector.cli", "sql", "--db", str(db),
                           *args], capture_output=True, text=True, timeout=timeout)


def start_sql(db: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "collector.cli", "sql", "--db", str(db),
                             *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


#: a query that runs for hours (a sum over 10^13 rows)
ENDLESS = "SELECT sum(i % 7) FROM range(10000000000000) t(i)"


def test_a_long_query_holds_neither_the_others_nor_past_the_server_cap(procs, tmp_path):
    db = tmp_path / "fleet.duckdb"
    col = procs.collector(db, free_port(), "--sql-timeout", "4", "--sql-workers", "2")
    side = Path(str(db) + ".collector.json")
    before = side.read_text()
    long = start_sql(db, "--csv", "--timeout", "120", ENDLESS)
    try:
        time.sleep(1.0)
        t0 = time.monotonic()
        r = sql(db, "--csv", "SELECT 42 AS x")
        assert r.returncode == 0 and r.stdout.split() == ["x", "42"], r.stderr
        # answered beside the long one, not after it
        assert long.poll() is None, "the long query ended before the short one was answered"
        assert time.monotonic() - t0 < 4
        # the server's cap stops the long query, whatever the client's --timeout
        out, err = long.communicate(timeout=30)
        assert long.returncode == 2 and "4 s limit" in err, err
    finally:
        if long.poll() is None:
            long.kill()
            long.wait(10)
    # the sidecar cannot be overwritten, nor files read, through the running collector
    for q, needle in ((f"COPY (SELECT 'x' AS a) TO '{side}' (FORMAT json)",
                       "only queries are allowed"),
                      (f"EXPLAIN ANALYZE COPY (SELECT 1) TO '{side}'", "EXPLAIN ANALYZE"),
                      (f"SELECT content FROM read_text('{side}')", "disabled by configuration"),
                      # a script's every statement is checked: the second is refused
                      (f"SELECT 1; COPY (SELECT 'x' AS a) TO '{side}' (FORMAT json)",
                       "only queries are allowed")):
        r = sql(db, "--csv", q)
        assert r.returncode == 2 and needle in r.stderr, (q, r.stderr)
    assert side.read_text() == before
    assert procs.term(col) == 0


def test_customers_office_certificates_see_only_their_own_rows(procs, tmp_path):
    """The tenant comes from the certificate (through the access control), never from a
    flag the client sends; and the transport lets a machine in beside 150 idle sockets
    that never start TLS."""
    d = tmp_path / "pki"
    pki("init", "--dir", str(d))
    for c, m in (("acme", "T1"), ("beta", "B1")):
        pki("issue", "--dir", str(d), "--customer", c, "--machine", m)
    out = pki("issue", "--dir", str(d), "--customer", "acme", "--office")
    assert "--cert" in out
    r = subprocess.run([sys.executable, "-m", "collector.cli", "pki", "issue", "--dir",
                        str(d), "--customer", "collector", "--machine", "x"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "reserved" in r.stderr, r.stderr
    port, db = free_port(), tmp_path / "fleet.duckdb"
    col = procs.collector(db, port, "--pki-poll", "1", tls_dir=d)

    def cred(*parts):
        base = d.joinpath(*parts)
        return (str(d / "ca.pem"), str(base) + ".pem", str(base) + ".key")
    now = time.time()
    for c, m in (("acme", "T1"), ("beta", "B1")):
        batch = wire.IngestBatch(1, c, m, [wire.CycleSummary(
            i, "cleaning", now - 600 + 60 * i, now - 570 + 60 * i, "fub", None, None, 0.01)
            for i in range(2)])
        assert len(ask_collector(port, cred("machines", c, m), f"fleet/{c}/{m}/ingest",
                                 batch)) == 1
    office = str(d / "office" / "acme.pem")
    r = sql(db, "--csv", "--cert", office,
            "SELECT customer_id, count(*) AS n FROM cycles GROUP BY 1")
    assert r.returncode == 0 and r.stdout.split() == ["customer_id,n", "acme,2"], r.stderr
    r = sql(db, "--csv", "--cert", office, "--customer", "beta", "SELECT 1")
    assert r.returncode == 2 and "is customer acme's" in r.stderr, r.stderr
    # the collector's own certificate (the office's administrators) sees everyone
    r = sql(db, "--csv", "SELECT count(DISTINCT customer_id) AS n FROM cycles")
    assert r.stdout.split() == ["n", "2"], r.stderr
    # beneath the command line: the access control lets acme's certificate reach its own
    # face only; and a machine's certificate none
    key = json.loads(Path(str(db) + ".collector.json").read_text())["sql_key"]
    q = wire.SqlQuery(wire.SCHEMA_VERSION, "SELECT count(*) FROM cycles")
    q_beta = wire.SqlQuery(wire.SCHEMA_VERSION, "SELECT count(*) FROM cycles",
                           customer="beta")
    mine = ask_collector(port, cred("office", "acme"), f"{key}/acme", q)
    assert [wire.decode(x.ok.payload.to_bytes()).rows for x in mine] == [[[2]]]
    refused = ask_collector(port, cred("office", "acme"), f"{key}/acme", q_beta)
    assert "cannot query customer beta" in wire.decode(refused[0].ok.payload.to_bytes()).error
    assert ask_collector(port, cred("office", "acme"), key, q_beta) == []
    assert ask_collector(port, cred("office", "acme"), f"{key}/beta", q) == []
    assert ask_collector(port, cred("office", "acme"), f"{key}/*", q) == []
    assert ask_collector(port, cred("machines", "acme", "T1"), f"{key}/acme", q) == []
    assert ask_collector(port, cred("machines", "acme", "T1"), key, q) == []

    # revoked, the office certificate (even a copy of its key) is shut out at the
    # collector's next PKI check
    import shutil
    shutil.copy(office, tmp_path / "stolen.pem")
    shutil.copy(d / "office" / "acme.key", tmp_path / "stolen.key")
    stolen = (str(d / "ca.pem"), str(tmp_path / "stolen.pem"), str(tmp_path / "stolen.key"))
    assert len(ask_collector(port, stolen, f"{key}/acme", q)) == 1      # before: it works
    pki("revoke", "--dir", str(d), "--customer", "acme", "--office")
    wait_until(lambda: "reopening the Zenoh session" in col.log_path.read_text(), 20,
               "the collector to take the revocation")
    wait_until(lambda: "collector listening" in col.log_path.read_text().split(
        "reopening the Zenoh session")[-1], 20, "the collector to reopen")
    assert ask_collector(port, stolen, f"{key}/acme", q) == []
    r = sql(db, "--csv", "--cert", office, "SELECT 1")
    assert r.returncode == 2, r.stdout

    # 150 idle TCP connections that never start TLS: a machine still gets in at once
    socks = [socket.create_connection(("127.0.0.1", port)) for _ in range(150)]
    try:
        time.sleep(0.5)
        t0 = time.monotonic()
        later = wire.IngestBatch(1, "acme", "T1", [wire.CycleSummary(
            2, "cleaning", now - 100, now - 70, "fub", None, None, 0.01)])
        assert len(ask_collector(port, cred("machines", "acme", "T1"),
                                 "fleet/acme/T1/ingest", later)) == 1
        assert time.monotonic() - t0 < 5.0    # at once: a blocked listener takes ~15 s
    finally:
        for s in socks:
            s.close()

    assert procs.term(col) == 0


@pytest.mark.xfail(strict=True, reason="Zenoh's TLS listener (1.10) pauses its accept loop "
                   "about 0.1 s after each failed handshake: 150 sockets closed before TLS "
                   "keep new machines out for about 15 s (docs/fleet.md, Security)")
def test_failed_handshakes_do_not_keep_machines_out(procs, tmp_path):
    d = tmp_path / "pki"
    pki("init", "--dir", str(d))
    pki("issue", "--dir", str(d), "--customer", "acme", "--machine", "T1")
    port, db = free_port(), tmp_path / "fleet.duckdb"
    procs.collector(db, port, tls_dir=d)
    base = d / "machines" / "acme" / "T1"
    cred = (str(d / "ca.pem"), f"{base}.pem", f"{base}.key")
    socks = [socket.create_connection(("127.0.0.1", port)) for _ in range(150)]
    time.sleep(0.5)
    for s in socks:
        s.close()
    t0 = time.monotonic()
    try:
        with zenoh.open(client_config([f"tls/127.0.0.1:{port}"], cred)):
            pass
    except zenoh.ZError:
        pass
    assert time.monotonic() - t0 < 2.0



def test_plain_tcp_beyond_loopback_keeps_sql_and_admin_on_loopback(tmp_path, monkeypatch):
    """Without TLS nobody can be told apart: a collector listening beyond loopback offers
    its SQL and admin faces only on a loopback endpoint of their own. (The test listens
    on loopback and has the collector take it for a public address.)"""
    from collector.ingest import serve as serve_mod
    monkeypatch.setattr(serve_mod, "is_loopback", lambda ep: False)
    port, db = free_port(), tmp_path / "fleet.duckdb"
    ready, stop = threading.Event(), threading.Event()
    t = threading.Thread(target=serve_mod.serve, args=(str(db), [f"tcp/127.0.0.1:{port}"]),
                         kwargs={"ready": ready, "stop": stop}, daemon=True)
    t.start()
    try:
        assert ready.wait(20)
        info = json.loads(Path(str(db) + ".collector.json").read_text())
        assert info["query_endpoints"] != info["listen"]
        assert info["query_endpoints"][0].startswith("tcp/127.0.0.1:")
        q = wire.encode(wire.SqlQuery(wire.SCHEMA_VERSION, "SELECT 42"))
        with zenoh.open(client_config([f"tcp/127.0.0.1:{port}"])) as s:
            got = [r for r in s.get(info["sql_key"], payload=q, timeout=2) if r.ok]
            got += [r for r in s.get(info["admin_key"], payload=b"{}", timeout=2) if r.ok]
        assert got == []                                  # not on the public endpoint
        r = sql(db, "--csv", "SELECT 42 AS x")            # the office tools find theirs
        assert r.returncode == 0 and r.stdout.split() == ["x", "42"], r.stderr
    finally:
        stop.set()
        t.join(20)


@pytest.mark.parametrize("ep,loop", [("tcp/127.0.0.1:7447", True), ("tls/127.0.0.2:1", True),
                                     ("tcp/localhost:7447", True), ("tcp/[::1]:7447", True),
                                     ("tcp/0.0.0.0:7447", False), ("tcp/[::]:7447", False),
                                     ("tcp/10.0.0.5:7447", False),
                                     ("tcp/collector.example:7447", False)])
def test_what_counts_as_loopback(ep, loop):
    from collector.ingest.serve import is_loopback
    assert is_loopback(ep) is loop


def test_keys_handed_over_apart_from_the_pki(procs, tmp_path):
    """As under systemd's LoadCredential=: the collector's and the machine's private keys
    come from elsewhere (--tls-key), the PKI directory holding only certificates."""
    import shutil

    from tests.test_fleet import make_log
    d = tmp_path / "pki"
    pki("init", "--dir", str(d))
    pki("issue", "--dir", str(d), "--customer", "acme", "--machine", "T1")
    creds = tmp_path / "credentials"
    creds.mkdir()
    (d / "collector.key").rename(creds / "collector.key")
    (d / "machines" / "acme" / "T1.key").rename(creds / "machine.key")
    port, db = free_port(), tmp_path / "fleet.duckdb"
    r = subprocess.run([sys.executable, "-m", "collector.cli", "serve", "--db", str(db),
                        "--listen", f"tls/127.0.0.1:{port}", "--tls-dir", str(d)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "collector.key: missing" in r.stderr, r.stderr
    procs.collector(db, port, "--tls-key", str(creds / "collector.key"), tls_dir=d)
    # the office's administrators on this host (root) keep reading the PKI's own copy
    shutil.copy(creds / "collector.key", d / "collector.key")
    log, prof, n = make_log(tmp_path / "logs", "T1", 600, 3, "short")

    def replay(*extra):
        return procs.start("agent.cli.main", "replay", str(log), "--machine", str(prof),
                           "--customer", "acme", "--connect", f"tls/127.0.0.1:{port}",
                           "--spool", str(tmp_path / "spool"), "--timeout", "60",
                           "--tls-dir", str(d), *extra, name="agent")
    bad = replay()
    assert bad.wait(60) == 2 and "T1.key: missing" in bad.log_path.read_text()
    ok = replay("--tls-key", str(creds / "machine.key"))
    assert ok.wait(90) == 0, ok.log_path.read_text()
    r = sql(db, "--csv", "SELECT count(*) AS n FROM cycles")
    assert r.stdout.split() == ["n", str(n)], r.stderr
