"""Red team (A): customer and machine ids follow one grammar at every entry, and the PKI
never writes outside PKI/machines/<customer>/."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from collector.store.db import Store
from shared import wire

BAD_IDS = ["..", ".", ".hidden", "", "a/b", "a\x00b", "acme\u202egnp", "x" * 5000, "a b",
           "-x", "a*", "\u00e9"]
GOOD_IDS = ["L120H-0042", "M-LONG", "B001", "acme", "gravelco", "gravel-co", "T1", "m1",
            "A", "a", "L120-1", "LIVE-1", "T-OP", "A00", "unregistered", "x" * 64,
            "site.north_2"]


def cli(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True,
                          timeout=timeout)


def one_line_error(r, *words):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert len(lines[0]) < 400


def test_the_id_grammar():
    from shared import ids
    for x in GOOD_IDS:
        assert ids.check_id(x, "machine id") == x
    for x in BAD_IDS:
        with pytest.raises(ValueError, match="machine id"):
            ids.check_id(x, "machine id")
        with pytest.raises(ValueError):
            wire.keys.machine("acme", x)


# -- (A) the PKI stays in its directory -------------------------------------------------

def test_pki_issue_cannot_overwrite_the_ca_or_the_collector(tmp_path):
    d = tmp_path / "pki"
    assert cli("collector.cli", "pki", "init", "--dir", str(d)).returncode == 0
    before = {f: (d / f).read_bytes() for f in ("ca.key", "ca.pem", "collector.key",
                                                 "collector.pem")}
    for cust, mach in (("..", "ca"), ("..", "collector"), ("acme", "../../ca"),
                       ("acme\u202e", "T1"), ("acme", "x" * 5000), (".", "ca")):
        for action in ("issue", "revoke"):
            r = cli("collector.cli", "pki", action, "--dir", str(d), "--customer", cust,
                    "--machine", mach)
            bad = cust if not wire_ok(cust) else mach
            one_line_error(r, ascii(bad)[:20], "letters")
    assert {f: (d / f).read_bytes() for f in before} == before
    assert not (d / "machines").exists() or not any((d / "machines").rglob("*.key"))


def wire_ok(x):
    from shared import ids
    try:
        ids.check_id(x)
        return True
    except ValueError:
        return False


def test_pki_paths_stay_under_machines_customer(tmp_path):
    from collector.access import pki
    from shared.errors import UsageError
    d = tmp_path / "pki"
    pki.init(d, ["127.0.0.1"])
    for c, m in (("..", "ca"), ("acme", "a\x00b"), ("acme", ".."), ("a/b", "c")):
        with pytest.raises(UsageError):
            pki.machine_paths(d, c, m)
        with pytest.raises(UsageError):
            pki.issue_machine(d, c, m)
    pem, key = pki.machine_paths(d, "acme", "T1")
    assert pem.resolve().parent == (d / "machines" / "acme").resolve()
    # a symbolic link planted in the PKI does not lead the writes out of it
    (d / "machines").mkdir(exist_ok=True)
    os.symlink(d, d / "machines" / "evil")
    with pytest.raises(UsageError, match="outside"):
        pki.issue_machine(d, "evil", "ca")


def test_cli_entries_refuse_bad_ids(tmp_path):
    prof = tmp_path / "m.toml"
    body = ('[machine]\nid = "{}"\nmodel = "L120H"\nmax_load = 6.0\n'
            'metres_per_shaft_rad = 0.05\n[load_model]\na = 0.031\nb = -1.9\n')
    prof.write_text(body.format("M1"))
    common = ["--connect", "tcp/127.0.0.1:9", "--spool", str(tmp_path / "s")]
    for cmd in (["replay"], ["run", "--realtime"]):
        r = cli("agent.cli.main", *cmd, str(tmp_path / "none.csv"), "--machine", str(prof),
                "--customer", "..", *common)
        one_line_error(r, "'..'", "customer")
    prof.write_text(body.format("../ca"))
    r = cli("agent.cli.main", "replay", str(tmp_path / "none.csv"), "--machine", str(prof),
            "--customer", "acme", *common)
    one_line_error(r, "'../ca'", "machine")
    db = tmp_path / "f.duckdb"
    Store(db).close()
    one_line_error(cli("collector.cli", "sql", "--db", str(db), "--customer", "acme\u202e",
                       "SELECT 1"), "customer")
    one_line_error(cli("collector.cli", "machines", "--db", str(db), "--tz", "..",
                       "Europe/Stockholm"), "'..'", "machine")




def test_the_agent_refuses_what_the_collector_would(tmp_path):
    """A profile whose hello the collector refuses (max_load over 100 t) and a pattern
    kind outside the collector's rule fail at the start, not in the spool."""
    from agent.cycles.patterns import load_patterns
    from shared.errors import PatternError
    prof = tmp_path / "m.toml"
    prof.write_text('[machine]\nid = "M1"\nmodel = "L120H"\nmax_load = 150.0\n'
                    'metres_per_shaft_rad = 0.05\n[load_model]\na = 0.031\nb = -1.9\n')
    r = cli("agent.cli.main", "replay", str(tmp_path / "none.csv"), "--machine", str(prof),
            "--customer", "acme", "--connect", "tcp/127.0.0.1:9", "--spool",
            str(tmp_path / "s"))
    one_line_error(r, "machine.max_load", "150.0")
    p = tmp_path / "p.toml"
    p.write_text('[[pattern]]\nkind = "Timber"\nregex = "f b"\npriority = 1\n')
    with pytest.raises(PatternError, match="'kind' must be"):
        load_patterns(str(p))
