"""Red-team attacks on the network faces before authentication, kept as regressions:
the Zenoh TLS listener's handshake limit (real sessions and sockets on loopback)."""

from __future__ import annotations

import json
import os
import socket
import time

import pytest
import zenoh

from shared import zconfig
from shared.zconfig import client_config, collector_config
from tests.fleet import free_port


@pytest.fixture(scope="module")
def pki_dir(tmp_path_factory):
    from collector.access import pki
    d = tmp_path_factory.mktemp("pki")
    pki.init(d, ["127.0.0.1", "localhost"])
    pki.issue_machine(d, "acme", "T1")
    return d


def _listen(c: zenoh.Config) -> list[str]:
    return json.loads(c.get_json("listen/endpoints"))


def test_tls_listen_endpoints_carry_the_handshake_timeout(pki_dir):
    """Zenoh takes the TLS handshake timeout from the listen endpoint only: the
    collector's TLS endpoints get it, one naming its own keeps it, TCP has none."""
    tls = (str(pki_dir / "ca.pem"), str(pki_dir / "collector.pem"),
           str(pki_dir / "collector.key"))
    ms = zconfig.TLS_HANDSHAKE_TIMEOUT_MS
    c = collector_config(["tls/127.0.0.1:7447", "tls/127.0.0.1:7448#so_rcvbuf=65536",
                          "tls/127.0.0.1:7449#tls_handshake_timeout_ms=900",
                          "tcp/127.0.0.1:7450"], tls=tls)
    assert _listen(c) == [f"tls/127.0.0.1:7447#tls_handshake_timeout_ms={ms}",
                          f"tls/127.0.0.1:7448#so_rcvbuf=65536;tls_handshake_timeout_ms={ms}",
                          "tls/127.0.0.1:7449#tls_handshake_timeout_ms=900",
                          "tcp/127.0.0.1:7450"]
    for key, value in zconfig.COLLECTOR_LIMITS.items():
        assert json.loads(c.get_json(key)) == value, key


def test_a_silent_tls_socket_is_closed_at_the_handshake_timeout(pki_dir, monkeypatch):
    """A socket that never starts TLS is closed after TLS_HANDSHAKE_TIMEOUT_MS (Zenoh's
    own default keeps it 10 s)."""
    monkeypatch.setattr(zconfig, "TLS_HANDSHAKE_TIMEOUT_MS", 1000)
    port = free_port()
    tls = (str(pki_dir / "ca.pem"), str(pki_dir / "collector.pem"),
           str(pki_dir / "collector.key"))
    with zenoh.open(collector_config([f"tls/127.0.0.1:{port}"], tls=tls)):
        time.sleep(0.3)
        with socket.create_connection(("127.0.0.1", port)) as g:
            g.settimeout(8)
            t0 = time.monotonic()
            try:
                assert g.recv(1) == b""
            except ConnectionResetError:
                pass
            took = time.monotonic() - t0
    assert 0.5 < took < 3.0, f"closed after {took:.1f} s"


def test_a_few_failed_handshakes_delay_an_honest_session_briefly(pki_dir):
    """20 connections sending 64 random bytes each, then an honest mTLS session: it
    opens within 5 s (Zenoh 1.10 pauses its TLS accept loop 0.1 s per failed handshake,
    so about 2 s here; a storm of many more is the firewall's to stop, docs/fleet.md)."""
    port = free_port()
    d = pki_dir
    tls = (str(d / "ca.pem"), str(d / "collector.pem"), str(d / "collector.key"))
    cred = (str(d / "ca.pem"), str(d / "machines" / "acme" / "T1.pem"),
            str(d / "machines" / "acme" / "T1.key"))
    with zenoh.open(collector_config([f"tls/127.0.0.1:{port}"], tls=tls)):
        time.sleep(0.3)
        for _ in range(20):
            with socket.create_connection(("127.0.0.1", port)) as g:
                g.send(os.urandom(64))
        t0 = time.monotonic()
        opened = False
        while not opened and time.monotonic() - t0 < 8:
            try:
                with zenoh.open(client_config([f"tls/127.0.0.1:{port}"], cred)):
                    opened = True
            except zenoh.ZError:
                pass
        took = time.monotonic() - t0
    assert opened and took < 5.0, f"no honest session within 5 s ({took:.1f} s)"


_SERVE = ["serve", "--db", "x.duckdb", "--listen", "tcp/127.0.0.1:7447"]


@pytest.mark.parametrize("argv,flag,bad", [
    (_SERVE, "--sql-timeout", ["nan", "inf", "0", "-1", "1e9"]),
    (_SERVE, "--checkpoint-every", ["0", "nan", "-5", "inf"]),
    (_SERVE, "--export-every", ["0", "nan", "inf"]),
    (_SERVE, "--pki-poll", ["nan", "inf", "-1", "0.01"]),
    (_SERVE, "--sql-workers", ["0", "-1", "1000"]),
    (_SERVE, "--tenant-memory", ["nan", "0", "inf", "-1"]),
    (["aemp", "--db", "x.duckdb", "--out", "d"], "--refresh", ["nan", "inf", "-1"]),
    (["aemp", "--db", "x.duckdb", "--out", "d"], "--timeout", ["nan", "inf", "0"]),
    (["report", "--db", "x.duckdb", "--customer", "a", "--out", "d"], "--timeout",
     ["nan", "-1"]),
    (["sql", "--db", "x.duckdb", "SELECT 1"], "--timeout", ["nan", "inf", "0"]),
    (["bench"], "--agents", ["0", "-3", "1000000"]),
    (["bench"], "--batch", ["0", "100000"]),
    (["bench"], "--procs", ["0", "1000"]),
    (["bench"], "--lake", ["-1", "1e3", "10000000000"]),
])
def test_nonsense_numbers_are_refused_before_anything_starts(argv, flag, bad, capsys):
    """NaN, infinities, zero and negatives where they make no sense, and absurd sizes:
    one error line naming the option and the accepted range, exit 2, nothing run
    (`serve --sql-timeout nan` took the server's cap off; `--checkpoint-every 0` kept an
    idle collector busy)."""
    from collector.cli.main import main
    for value in bad:
        assert main([*argv, flag, value]) == 2, (flag, value)
        err = capsys.readouterr().err
        assert err.startswith(f"error: {flag} '{value}': expected "), err
        assert len(err.strip().splitlines()) == 1, err


def test_sensible_numbers_still_parse():
    from collector.cli.common import SECONDS_MAX, OutOfRange, bounded
    assert bounded(float, 0.1, SECONDS_MAX, off=0)("0") == 0
    assert isinstance(bounded(float, 0.1, SECONDS_MAX, off=0)("0.05"), OutOfRange)
    assert isinstance(bounded(int, 1, 64)("x"), OutOfRange)
    assert bounded(float, 0, SECONDS_MAX, above=True)("0.5") == 0.5
    assert bounded(int, 1, 64)("64") == 64


def test_fetch_cycle_to_a_tls_endpoint_needs_certificates(capsys):
    """fetch-cycle documented a TLS mode without --db that had no way to be given
    certificates: a tls/ endpoint without --tls-dir (or --db) is one error line."""
    from collector.cli.main import main
    assert main(["fetch-cycle", "--connect", "tls/127.0.0.1:9", "--machine", "M1",
                 "--customer", "acme", "--seq", "1", "--out", "x.parquet"]) == 2
    err = capsys.readouterr().err
    assert "needs --tls-dir PKI" in err and len(err.strip().splitlines()) == 1, err
