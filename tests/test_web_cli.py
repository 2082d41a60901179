"""``fleet-collector web`` as a command (on the file, through a running collector, over
the lake; bad input) and its pages in headless Chromium."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from tests.fleet import PY, free_port, wait_until
from tests.webpages import get, q, serving, two_customers


@pytest.fixture
def two_db(tmp_path):
    return two_customers(tmp_path / "two.duckdb")


@pytest.fixture
def serve():
    yield from serving()


def _web(*args: str, tmp: Path) -> tuple[subprocess.Popen, str]:
    """``fleet-collector web`` started on a free port; it and its address."""
    log = tmp / f"web-{time.monotonic_ns()}.log"
    p = subprocess.Popen([PY, "-m", "collector.cli", "web", "--listen", "127.0.0.1:0",
                          *args], stdout=log.open("wb"), stderr=subprocess.STDOUT,
                         stdin=subprocess.DEVNULL)
    try:
        line = wait_until(lambda: next((ln for ln in log.read_text().splitlines()
                                        if ln.startswith("serving ")), None)
                          or p.poll() is not None, 30, "the web command")
        if p.poll() is not None:
            raise AssertionError(f"web exited {p.returncode}: {log.read_text()}")
    except BaseException:
        _stop(p)
        raise
    return p, str(line).rsplit(" at ", 1)[1].rstrip("/")


def _stop(p: subprocess.Popen) -> int:
    if p.poll() is None:
        os.kill(p.pid, signal.SIGTERM)
    try:
        return p.wait(15)
    except subprocess.TimeoutExpired:
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
        raise


def test_web_command_end_to_end(two_db, tmp_path):
    p, url = _web("--db", str(two_db), tmp=tmp_path)
    try:
        assert url.startswith("http://127.0.0.1:")
        code, _, text = get(url + "/")
        assert code == 200 and "two.duckdb, every customer" in text
        code, _, text = get(url + q("SELECT count(*) AS n FROM cycles", "csv"))
        assert code == 200 and text == "n\n5\n"
        code, _, text = get(url + q("INSERT INTO cycles SELECT * FROM cycles"))
        assert code == 400 and "only queries are allowed here, not INSERT" in text
    finally:
        assert _stop(p) == 0


def test_web_through_a_running_collector(two_db, tmp_path, procs):
    """The file held by `serve`: the pages' queries go through it, a tenant's too."""
    procs.collector(two_db, free_port())
    p, url = _web("--db", str(two_db), "--customer", "beta", tmp=tmp_path)
    try:
        code, _, text = get(url + "/table/machines")
        assert code == 200 and "b7" in text and "m1" not in text
        code, _, text = get(url + q("SELECT count(*) AS n FROM cycles", "csv"))
        assert code == 200 and text == "n\n2\n"
        code, _, text = get(url + q("COPY cycles TO 'out.csv'"))
        assert code == 400 and "only queries are allowed here, not COPY" in text
        assert not (tmp_path / "out.csv").exists()
    finally:
        assert _stop(p) == 0


def test_web_over_the_lake(two_db, tmp_path):
    from collector.publish.lake import export_lake
    from shared import duck
    con = duck.connect(str(two_db), read_only=True)
    try:
        export_lake(con, tmp_path / "lake")
    finally:
        con.close()
    p, url = _web("--lake", str(tmp_path / "lake"), "--customer", "acme", tmp=tmp_path)
    try:
        code, _, text = get(url + "/")
        assert code == 200 and "lake lake, customer acme" in text
        code, _, text = get(url + q("SELECT machine_id, count(*) AS n FROM cycles "
                                    "GROUP BY 1", "csv"))
        assert code == 200 and text == "machine_id,n\nm1,3\n"
    finally:
        assert _stop(p) == 0


@pytest.mark.parametrize("args, msg", [
    (["--db", "nope.duckdb"], "nope.duckdb: no such database"),
    (["--db", "{db}", "--listen", "127.0.0.1"], "--listen '127.0.0.1': expected HOST:PORT"),
    (["--db", "{db}", "--listen", "127.0.0.1:70000"], "expected HOST:PORT"),
    (["--db", "{db}", "--timeout", "nan"], "--timeout 'nan': expected seconds"),
    (["--lake", "{db}", "--cert", "x.pem"], "--cert queries a running collector"),
    (["--db", "{db}", "--customer", "Bad Id"], "customer"),
    (["--db", "{db}", "--listen", "192.0.2.1:8016"], "--listen 192.0.2.1:8016:"),
])
def test_bad_input_is_one_line_exit_2(two_db, args, msg):
    argv = [a.replace("{db}", str(two_db)) for a in args]
    r = subprocess.run([PY, "-m", "collector.cli", "web", *argv], capture_output=True,
                       text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 2, r.stderr
    err = [ln for ln in r.stderr.splitlines() if "INFO" not in ln]
    assert len(err) == 1 and err[0].startswith("error: ") and msg in err[0], r.stderr


def test_a_port_in_use_is_one_line_exit_2(two_db):
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        r = subprocess.run([PY, "-m", "collector.cli", "web", "--db", str(two_db),
                            "--listen", f"127.0.0.1:{port}"], capture_output=True,
                           text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 2
    assert f"error: --listen 127.0.0.1:{port}: Address already in use" in r.stderr


# -- in a browser -----------------------------------------------------------------------

def _chromium() -> str | None:
    for name in (os.environ.get("CHROMIUM"), "chromium", "chromium-browser"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _browse(browser: str, url: str, *args: str) -> str:
    with tempfile.TemporaryDirectory(prefix="web_chromium_") as profile:
        r = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu",
                            "--no-first-run", "--disable-extensions",
                            "--disable-background-networking", "--no-proxy-server",
                            "--hide-scrollbars", f"--user-data-dir={profile}",
                            "--window-size=1280,1000", *args, url],
                           capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


SHOTS = os.environ.get("WEB_SHOTS")


@pytest.mark.skipif(_chromium() is None, reason="no chromium")
def test_pages_in_headless_chromium(two_db, serve, tmp_path):
    """The index and a view's page as Chromium renders them: the text a reader sees,
    and a screenshot of each (WEB_SHOTS=DIR keeps them, to look at)."""
    browser = _chromium()
    assert browser is not None
    s = serve(db=str(two_db))
    dom = _browse(browser, s.url + "/", "--dump-dom")
    assert "machine_profile" in dom and "timestamp with time zone" in dom
    dom = _browse(browser, s.url + "/view/cycle_facts", "--dump-dom")
    assert "view, rows 1 to 5 of 5" in dom and "short_loading" in dom
    out = Path(SHOTS) if SHOTS else tmp_path
    out.mkdir(parents=True, exist_ok=True)
    for name, path in (("index", "/"), ("view", "/view/machine_day")):
        shot = out / f"web-{name}.png"
        _browse(browser, s.url + path, f"--screenshot={shot}")
        data = shot.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, name


def test_web_with_a_customer_s_office_certificate(two_db, tmp_path, procs):
    """--cert: through the TLS collector as the certificate's customer, whatever the
    pages ask; another customer's id with it is refused before serving."""
    from tests.test_security import pki
    d = tmp_path / "pki"
    pki("init", "--dir", str(d))
    pki("issue", "--dir", str(d), "--customer", "acme", "--office")
    procs.collector(two_db, free_port(), tls_dir=d)
    cert = str(d / "office" / "acme.pem")
    p, url = _web("--db", str(two_db), "--cert", cert, tmp=tmp_path)
    try:
        code, _, text = get(url + "/table/machines")
        assert code == 200 and "m1" in text and "b7" not in text
        code, _, text = get(url + q("SELECT DISTINCT customer_id FROM cycles", "csv"))
        assert code == 200 and text == "customer_id\nacme\n"
        code, _, text = get(url + q("COPY cycles TO 'out.csv'"))
        assert code == 400 and "not COPY" in text
    finally:
        assert _stop(p) == 0
    r = subprocess.run([PY, "-m", "collector.cli", "web", "--db", str(two_db), "--cert", cert,
                        "--customer", "beta", "--listen", "127.0.0.1:0"],
                       capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 2 and "is customer acme's: it cannot query customer beta" \
        in r.stderr, r.stderr
