"""What an operator sees when the network setup is wrong: one `error:` line naming the
endpoint, exit 2 (replay: 4 when nobody acknowledges within --timeout), at once, never a
traceback or a stream of retries; and --version on both tools."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from importlib import metadata

import pytest

from tests.fleet import free_port
from tests.test_fleet import make_log


def run(*args, timeout=60):
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True,
                       timeout=timeout, stdin=subprocess.DEVNULL)
    r.elapsed = time.monotonic() - t0
    return r


def serve(tmp_path, *endpoints):
    listen = [a for ep in endpoints for a in ("--listen", ep)]
    return run("collector.cli", "serve", "--db", str(tmp_path / "fleet.duckdb"), *listen,
               "--log-level", "WARNING")


def one_error_line(r, *needles, code=2):
    lines = r.stderr.strip().splitlines()
    assert r.returncode == code, (r.returncode, r.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr[-2000:]
    for n in needles:
        assert n in lines[0], (n, lines[0])
    assert "Traceback" not in r.stderr and ".rs:" not in r.stderr
    return lines[0]


def test_serve_on_a_port_in_use(tmp_path, procs):
    with socket.socket() as s:                      # someone else holds the port
        s.bind(("127.0.0.1", 0))
        s.listen()
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        r = serve(tmp_path, ep)
    one_error_line(r, f"cannot listen on {ep}", "Address already in use")
    assert r.elapsed < 10                           # at once, not after a retry loop
    port = free_port()                              # a collector holds it
    procs.collector(tmp_path / "first.duckdb", port)
    r = serve(tmp_path, f"tcp/127.0.0.1:{port}")
    one_error_line(r, f"cannot listen on tcp/127.0.0.1:{port}", "Address already in use")
    assert r.elapsed < 10
    assert not (tmp_path / "fleet.duckdb.collector.json").exists()


BAD = [("tcp/127.0.0.1:0", "port must be a number in 1-65535, not '0'"),
       ("tcp/127.0.0.1:70000", "not '70000'"),
       ("tcp/127.0.0.1:abc", "not 'abc'"),
       ("tcp/127.0.0.1:", "not ''"),
       ("tcp/127.0.0.1", "is not PROTO/HOST:PORT"),
       ("tcp127.0.0.1:7447", "is not PROTO/HOST:PORT"),
       ("http/127.0.0.1:7447", "is not PROTO/HOST:PORT")]


@pytest.mark.parametrize("ep,why", BAD)
def test_serve_with_a_bad_endpoint(tmp_path, ep, why):
    r = serve(tmp_path, ep)
    one_error_line(r, f"endpoint '{ep}'", why)
    r = run("collector.cli", "serve", "--db", str(tmp_path / "f.duckdb"), "--listen",
            f"tcp/127.0.0.1:{free_port()}", "--connect", ep)
    one_error_line(r, f"endpoint '{ep}'", why)


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    return make_log(tmp_path_factory.mktemp("logs"), "E1", 300, 5)


def replay(log, tmp_path, ep, *extra):
    return run("agent.cli.main", "replay", str(log[0]), "--machine", str(log[1]),
               "--customer", "acme", "--connect", ep, "--spool", str(tmp_path / "spool"),
               *extra)


@pytest.mark.parametrize("ep,why", BAD[:5])
def test_replay_with_a_bad_endpoint(log, tmp_path, ep, why):
    r = replay(log, tmp_path, ep, "--timeout", "20")
    one_error_line(r, f"endpoint '{ep}'", why)
    assert r.elapsed < 15


def test_replay_to_nobody_and_fetch_from_nobody(log, tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"             # valid, but nobody listens
    r = replay(log, tmp_path, ep, "--timeout", "2", "--log-level", "ERROR")
    one_error_line(r, "timed out after 2 s", f"the collector at {ep}", code=4)
    assert r.elapsed < 20
    r = run("collector.cli", "fetch-cycle", "--machine", "E1", "--seq", "0", "--out",
            str(tmp_path / "c.parquet"), "--connect", ep, "--customer", "acme")
    one_error_line(r, f"cannot reach {ep}")
    # no customer known: refused before any session (never a key expression)
    r = run("collector.cli", "fetch-cycle", "--machine", "E1", "--seq", "0", "--out",
            str(tmp_path / "c.parquet"), "--connect", ep)
    one_error_line(r, "give --customer")


def test_version_and_exit_codes_in_help():
    v = metadata.version("wheel-loader-usage")
    for mod, prog in (("agent.cli.main", "loader-agent"), ("collector.cli", "fleet-collector")):
        r = run(mod, "--version")
        assert r.returncode == 0 and r.stdout.strip() == f"{prog} {v}", r
        h = run(mod, "--help").stdout
        assert "exit status:" in h and "2 bad input" in h and "3 internal error" in h
    assert "port already in use" in run("collector.cli", "serve", "--help").stdout
    assert "exit status" in run("collector.cli", "sql", "--help").stdout


def test_a_bad_zenoh_configuration_file(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text("{ listen: ")
    r = run("collector.cli", "serve", "--db", str(tmp_path / "f.duckdb"), "--listen",
            f"tcp/127.0.0.1:{free_port()}", "-c", str(bad))
    one_error_line(r, str(bad), "not a usable Zenoh configuration")
    r = run("collector.cli", "serve", "--db", str(tmp_path / "f.duckdb"), "--listen",
            f"tcp/127.0.0.1:{free_port()}", "-c", str(tmp_path / "none.json5"))
    one_error_line(r, "none.json5", "No such file")
