"""Red-team attacks on what the office writes to disk, kept as regressions: the PKI's
modes under a hardened umask, outputs that must not follow planted symbolic links."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest


@pytest.fixture
def umask_077():
    old = os.umask(0o077)
    try:
        yield
    finally:
        os.umask(old)


def _modes(root: Path) -> dict[str, int]:
    out = {".": stat.S_IMODE(root.stat().st_mode)}
    for p in sorted(root.rglob("*")):
        out[str(p.relative_to(root))] = stat.S_IMODE(p.stat().st_mode)
    return out


def test_a_pki_made_under_umask_077_is_readable_by_the_service_user(tmp_path, umask_077):
    """Under umask 077 (hardened hosts) the directories were 0700, so the unit's
    unprivileged collector exited with "Permission denied: .../machines": directories
    0755, certificates and revoked.txt 0644, keys 0600, whatever the umask; a missing
    parent of the PKI gets 0755 too."""
    from collector.access import pki
    d = tmp_path / "etc" / "fleet" / "pki"
    pki.init(d, ["127.0.0.1"])
    pki.issue_machine(d, "acme", "T1")
    pki.issue_machine(d, "acme", "T2")
    pki.issue_office(d, "acme")
    pki.revoke(d, "acme", "T2")
    modes = _modes(d)
    for name, mode in modes.items():
        if (d / name).is_dir():
            assert mode == 0o755, (name, oct(mode))
        elif name.endswith(".key"):
            assert mode == 0o600, (name, oct(mode))
        else:                           # .pem, .pem.revoked, revoked.txt
            assert mode == 0o644, (name, oct(mode))
    assert {"machines", "machines/acme", "office", "revoked.txt", "ca.key",
            "machines/acme/T1.pem", "machines/acme/T2.pem.revoked"} <= set(modes)
    assert stat.S_IMODE((tmp_path / "etc" / "fleet").stat().st_mode) == 0o755


def test_issuing_mends_a_pki_made_with_0700_directories(tmp_path, umask_077):
    from collector.access import pki
    d = tmp_path / "pki"
    pki.init(d, ["127.0.0.1"])
    pki.issue_machine(d, "acme", "T1")
    for p in (d, d / "machines", d / "machines" / "acme"):
        os.chmod(p, 0o700)                         # as an older version left it
    pki.issue_machine(d, "acme", "T2")
    for p in (d, d / "machines", d / "machines" / "acme"):
        assert stat.S_IMODE(p.stat().st_mode) == 0o755, p


# -- outputs that must not follow a planted symbolic link ---------------------------------

T0 = 1_780_000_000.0


def _small_db(tmp_path: Path) -> Path:
    from collector.store.db import Store
    from shared import wire
    db = tmp_path / "f.duckdb"
    st = Store(db)
    st.upsert_machine(wire.Hello(1, "c", "m1", "L120H", 6.0, "t"), T0)
    st.insert_cycles([("c", "m1", wire.CycleSummary(i, "short_loading", T0 + 40 * i,
                                                    T0 + 40 * i + 30, "flbfub", 2.0, 5.0,
                                                    0.1)) for i in range(3)], T0)
    st.close()
    return db


@pytest.fixture
def victim(tmp_path):
    """A file of someone's that a planted link points at: it must stay as it is."""
    v = tmp_path / "victim.txt"
    v.write_text("precious\n")
    return v


def test_report_replaces_a_link_at_report_html(tmp_path, victim):
    from collector.publish.report import build_report
    from collector.query.run import run_sql
    db = _small_db(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.html").symlink_to(victim)
    path = build_report(lambda q: run_sql(str(db), q), "c", out)
    assert victim.read_text() == "precious\n"
    assert not path.is_symlink() and "<html" in path.read_text()


def test_aemp_files_replace_links_and_refuse_a_linked_folder(tmp_path, victim):
    from collector.publish.aemp import write_snapshot
    from collector.query.run import run_sql
    from shared.errors import UsageError
    db = _small_db(tmp_path)
    out = tmp_path / "out"
    (out / "Fleet").mkdir(parents=True)
    (out / "Fleet" / "1.json").symlink_to(victim)
    (out / "Fleet" / ".1.xml.tmp").symlink_to(victim)      # the name it once used
    write_snapshot(lambda q: run_sql(str(db), q, 1_000_000), out)
    assert victim.read_text() == "precious\n"
    assert not (out / "Fleet" / "1.json").is_symlink()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out2 = tmp_path / "out2"
    out2.mkdir()
    (out2 / "Fleet").symlink_to(elsewhere)
    with pytest.raises(UsageError, match="symbolic link"):
        write_snapshot(lambda q: run_sql(str(db), q, 1_000_000), out2)
    assert list(elsewhere.iterdir()) == []


def test_lake_export_refuses_links_in_the_lake(tmp_path, victim):
    from collector.publish.lake import export_lake
    from collector.publish.lake_files import LakeError
    from collector.store.db import Store
    from shared.errors import UsageError
    db = _small_db(tmp_path)
    st = Store(db)
    try:
        # a link at the lock file, at the manifest's name, and a partition's directory
        out = tmp_path / "lake"
        (out / "_manifests").mkdir(parents=True)
        shard = export_lake(st.con, tmp_path / "first").shard
        (out / "_manifests" / f".{shard}.lock").symlink_to(tmp_path / "planted-lock")
        with pytest.raises(UsageError, match="symbolic link"):
            export_lake(st.con, out)
        assert not (tmp_path / "planted-lock").exists()
        (out / "_manifests" / f".{shard}.lock").unlink()
        (out / "_manifests" / f"{shard}.json").symlink_to(victim)
        with pytest.raises(UsageError, match="symbolic link"):
            export_lake(st.con, out)
        assert victim.read_text() == "precious\n"
        (out / "_manifests" / f"{shard}.json").unlink()
        export_lake(st.con, out)                       # without the links it exports
        assert not (out / "_manifests" / f"{shard}.json").is_symlink()
        # a partition directory replaced by a link to elsewhere: refused, nothing there
        elsewhere = tmp_path / "elsewhere"
        elsewhere.mkdir()
        out3 = tmp_path / "lake3"
        (out3 / "cycles").mkdir(parents=True)
        (out3 / "cycles" / "customer_id=c").symlink_to(elsewhere)
        with pytest.raises(LakeError, match="symbolic link"):
            export_lake(st.con, out3)
        assert list(elsewhere.rglob("*.parquet")) == []
    finally:
        st.close()


def test_a_spool_refuses_links_at_its_files(tmp_path, victim):
    from agent.delivery.spool import Spool, SpoolError
    for name in ("spool.sqlite3", "spool.sqlite3-wal"):
        d = tmp_path / f"spool-{name}"
        d.mkdir()
        (d / name).symlink_to(victim)
        with pytest.raises(SpoolError, match="symbolic link"):
            Spool(d, "M1", "acme")
        assert victim.read_text() == "precious\n"
    s = Spool(tmp_path / "fresh", "M1", "acme")       # a spool of its own opens
    s.close()


# -- DuckDB: no extension installed or loaded behind the user's back ----------------------

ROOT = Path(__file__).resolve().parent.parent


def _raw_connects() -> list[str]:
    """Every call of duckdb.connect in the project's code (its parse tree: a command or
    an example inside a string is no call) but shared/duck.py's."""
    import ast
    found = []
    for sub in ("agent", "collector", "shared", "tools"):
        for p in sorted((ROOT / sub).rglob("*.py")):
            rel = str(p.relative_to(ROOT))
            if rel == "shared/duck.py":
                continue
            for node in ast.walk(ast.parse(p.read_text(), rel)):
                f = node.func if isinstance(node, ast.Call) else None
                if isinstance(f, ast.Attribute) and f.attr == "connect" and \
                        isinstance(f.value, ast.Name) and f.value.id == "duckdb":
                    found.append(f"{rel}:{node.lineno}")
    return found


def test_every_duckdb_connection_goes_through_shared_duck():
    assert _raw_connects() == []


def test_connections_install_and_load_no_extension(tmp_path):
    """The store's connection (and so the SQL face's cursors) and the in-memory ones:
    autoinstall and autoload off; a query that would need httpfs fails at once with
    DuckDB's message, fetching nothing."""
    import time

    import duckdb

    from collector.store.db import Store
    from shared import duck
    st = Store(tmp_path / "f.duckdb")
    try:
        for con in (st.con, st.con.cursor(), duck.connect()):
            assert con.execute("SELECT current_setting('autoinstall_known_extensions'), "
                               "current_setting('autoload_known_extensions')"
                               ).fetchall() == [(False, False)]
            t0 = time.monotonic()
            with pytest.raises(duckdb.Error, match="httpfs"):
                con.execute("SELECT * FROM read_csv('https://127.0.0.1:9/x.csv')").fetchall()
            assert time.monotonic() - t0 < 2
        # what the project uses is linked in: time zones (icu), Parquet, JSON
        assert st.con.execute("SELECT (TIMESTAMPTZ '2026-03-02 23:40:00+00' AT TIME ZONE "
                              "'Europe/Stockholm')::DATE::VARCHAR, "
                              "json_extract('{\"a\": 1}', '$.a')::INT").fetchall() == [
            ("2026-03-03", 1)]
    finally:
        st.close()


# -- a damaged WAL: one line that says what to do -----------------------------------------

_WRITE_AND_DIE = """
import os, sys
from collector.store.db import Store
from shared import wire
st = Store(sys.argv[1])
t0 = 1_780_000_000.0
st.upsert_machine(wire.Hello(1, "c", "m1", "L120H", 6.0, "t"), t0)
st.insert_cycles([("c", "m1", wire.CycleSummary(i, "short_loading", t0 + 40 * i,
                  t0 + 40 * i + 30, "flbfub", 2.0, 5.0, 0.1)) for i in range(50)], t0)
os._exit(0)     # no checkpoint, no close: the commits live in the WAL
"""


def test_a_wal_with_flipped_bytes_says_what_to_do(tmp_path):
    """serve exited with DuckDB's checksum error and no hint: the error names the WAL
    and how to start again; done as it says, the file opens as of its last checkpoint
    (what the agents' retention then refills)."""
    import subprocess
    import sys

    from collector.store.db import Store
    from shared.errors import UsageError
    db = tmp_path / "f.duckdb"
    subprocess.run([sys.executable, "-c", _WRITE_AND_DIE, str(db)], check=True, timeout=60,
                   cwd=ROOT)
    wal = Path(f"{db}.wal")
    data = bytearray(wal.read_bytes())
    assert len(data) > 1000
    for i in range(len(data) // 2, len(data) // 2 + 16):
        data[i] ^= 0xFF
    wal.write_bytes(bytes(data))
    with pytest.raises(UsageError) as e:
        Store(db)
    msg = str(e.value)
    assert "\n" not in msg and f"mv {wal} {wal}.damaged" in msg and "checksum" in msg, msg
    wal.rename(f"{wal}.damaged")
    st = Store(db)
    try:
        assert st.con.execute("SELECT count(*) FROM cycles").fetchall() == [(0,)]
    finally:
        st.close()
