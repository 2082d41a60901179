"""Helpers for tests with real processes: free loopback ports, child processes that are
always stopped (by their PID) when the test ends, bounded waiting."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

PY = sys.executable


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(pred, timeout: float, what: str, step: float = 0.05):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class Procs:
    """Children started by a test; ``cleanup`` kills the survivors by PID."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []
        self.n = 0

    def start(self, *args: str, name: str | None = None) -> subprocess.Popen:
        self.n += 1
        log = self.tmp / f"{name or 'proc'}-{self.n}.log"
        p = subprocess.Popen([PY, "-m", *args], stdout=log.open("wb"),
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        p.log_path = log  # type: ignore[attr-defined]
        self.procs.append(p)
        return p

    def collector(self, db: Path, port: int, *extra: str,
                  tls_dir: Path | None = None) -> subprocess.Popen:
        """``serve`` on 127.0.0.1:port (tls/ with the PKI ``tls_dir``), once it is up."""
        side = Path(str(db) + ".collector.json")
        side.unlink(missing_ok=True)      # a killed collector's: wait for the new one's
        listen = f"tls/127.0.0.1:{port}" if tls_dir else f"tcp/127.0.0.1:{port}"
        tls = ("--tls-dir", str(tls_dir)) if tls_dir else ()
        p = self.start("collector.cli", "serve", "--db", str(db), "--listen", listen, *tls,
                       *extra, name="collector")
        wait_until(lambda: side.exists() or p.poll() is not None, 20, "the collector")
        if p.poll() is not None:
            raise AssertionError(f"collector died: {p.log_path.read_text()}")
        return p

    def replay(self, log: Path, profile: Path, customer: str, port: int, spool: Path,
               *extra: str) -> subprocess.Popen:
        return self.start("agent.cli.main", "replay", str(log), "--machine", str(profile),
                          "--customer", customer, "--connect", f"tcp/127.0.0.1:{port}",
                          "--spool", str(spool), *extra, name="agent")

    @staticmethod
    def kill(p: subprocess.Popen) -> None:
        if p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
            p.wait(10)

    @staticmethod
    def term(p: subprocess.Popen, timeout: float = 20) -> int:
        if p.poll() is None:
            os.kill(p.pid, signal.SIGTERM)
        return p.wait(timeout)

    def cleanup(self) -> None:
        for p in self.procs:
            self.kill(p)


def sql(db: Path, query: str) -> list[list]:
    r = subprocess.run([PY, "-m", "collector.cli", "sql", "--db", str(db), "--json", query],
                       capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        raise AssertionError(f"sql failed: {r.stderr}")
    import json
    return [list(json.loads(line).values()) for line in r.stdout.splitlines()]
