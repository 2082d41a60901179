"""End to end through the real command line: simulate, identify, evaluate."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from agent.evaluate import score


def cli(*args, check=True):
    r = subprocess.run([sys.executable, "-m", "agent.cli.main", *args], capture_output=True,
                       text=True, timeout=300)
    if check and r.returncode != 0:
        raise AssertionError(f"exit {r.returncode}: {r.stderr}")
    return r


@pytest.fixture(scope="module")
def simdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    cli("simulate", "--out", str(d), "--operator", "intermediate", "--material", "shot_rock",
        "--mission", "mixed", "--duration", "1200", "--seed", "77")
    cli("simulate", "--out", str(d), "--name", "pq", "--format", "parquet", "--mission", "long",
        "--duration", "900", "--seed", "78", "--rate", "50")
    return d


SPEC_FIELDS = {"kind": str, "start": float, "end": float, "events": str, "fuel": float}


def test_help_for_every_command():
    for args in ([], ["identify"], ["simulate"], ["evaluate"], ["bench"]):
        r = cli(*args, "--help")
        assert "usage: loader-agent" in r.stdout
    assert "example" in cli("identify", "--help").stdout


def test_a_command_imports_only_its_own_module():
    # identify on a 10-hour log is measured against DuckDB's bare read of it (README):
    # the simulator, the fleet link and the rest of the subcommands stay unloaded
    code = ("import sys\nfrom agent.cli.main import main\n"
            "try:\n    main(['identify', '--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in sys.modules if m.startswith(('agent.cli.', "
            "'agent.simulate', 'agent.delivery', 'zenoh'))))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, check=True)
    loaded = r.stdout.strip().splitlines()[-1]
    assert "agent.cli.identify" in loaded
    for other in ("agent.cli.replay", "agent.cli.bench", "agent.simulate", "agent.delivery",
                  "zenoh"):
        assert other not in loaded, loaded


def test_identify_prints_spec_json_lines(simdir):
    r = cli("identify", str(simdir / "log.csv"), "--machine", str(simdir / "log.profile.toml"))
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    assert len(lines) > 20 and r.stderr == ""
    for c in lines:
        for k, typ in SPEC_FIELDS.items():
            assert isinstance(c[k], typ), (k, c)
        assert c["kind"] in ("short_loading", "long_loading", "cleaning", "dormant")
        assert set(c["events"]) <= set("abdflu")
        assert c["start"] < c["end"]
        if c["kind"].endswith("loading"):
            assert isinstance(c["distance"], float) and isinstance(c["load"], float)
        else:
            assert c["distance"] is None and c["load"] is None
    assert [c["start"] for c in lines] == sorted(c["start"] for c in lines)
    truth = [json.loads(x) for x in (simdir / "log.truth.jsonl").read_text().splitlines()]
    from agent.identifier import Cycle
    cycles = [Cycle(**c) for c in lines]
    s = score("cli", cycles, truth, 1.0)
    assert s.detection() >= 0.95 and s.invented == 0


def test_parquet_and_csv_give_the_same_cycles(simdir, tmp_path):
    import duckdb
    csv = tmp_path / "pq.csv"
    duckdb.sql(f"COPY (SELECT * FROM '{simdir / 'pq.parquet'}') TO '{csv}' (HEADER)")
    prof = str(simdir / "pq.profile.toml")
    a = cli("identify", str(simdir / "pq.parquet"), "--machine", prof).stdout
    b = cli("identify", str(csv), "--machine", prof).stdout
    assert a == b and a.count("long_loading") >= 5


def test_summary(simdir):
    r = cli("identify", str(simdir / "log.csv"), "--machine", str(simdir / "log.profile.toml"),
            "--summary")
    assert "time share" in r.stdout and "unspecified" in r.stdout and "t/h" in r.stdout
    assert "intermediate" in r.stdout   # the operator table (paper's table 2)
    j = json.loads(cli("identify", str(simdir / "log.csv"), "--machine",
                       str(simdir / "log.profile.toml"), "--summary", "--json").stdout)
    assert abs(sum(j["time_share"].values()) - 1.0) < 1e-3
    assert j["tonnes_per_hour"] > 0 and j["tonnes_per_litre"] > 0


def test_bad_inputs_exit_2_with_a_clear_message(simdir, tmp_path):
    bad = tmp_path / "bad.csv"
    lines = (simdir / "log.csv").read_text().splitlines()
    cells = lines[5].split(",")
    cells[4] = "up"
    lines[5] = ",".join(cells)
    bad.write_text("\n".join(lines[:50]) + "\n")
    r = cli("identify", str(bad), "--machine", str(simdir / "log.profile.toml"), check=False)
    assert r.returncode == 2 and r.stdout == ""
    assert "error:" in r.stderr and "column 'lift_angle', row 5" in r.stderr
    assert "Traceback" not in r.stderr
    r = cli("identify", str(simdir / "log.csv"), "--machine", str(tmp_path / "none.toml"),
            check=False)
    assert r.returncode == 2 and "cannot read machine profile" in r.stderr
    r = cli("identify", str(simdir / "log.csv"), "--machine", str(simdir / "log.profile.toml"),
            "--patterns", str(bad), check=False)
    assert r.returncode == 2 and "not valid TOML" in r.stderr
    r = cli("simulate", "--out", str(tmp_path), "--rate", "400", check=False)
    assert r.returncode == 2 and "--rate must lie in 10-50" in r.stderr


def test_paper_patterns_selectable(simdir):
    r = cli("identify", str(simdir / "log.csv"), "--machine", str(simdir / "log.profile.toml"),
            "--patterns", "paper")
    assert r.stdout.count("\n") > 5


def test_a_closed_pipe_is_not_an_error(simdir):
    p = subprocess.Popen([sys.executable, "-m", "agent.cli.main", "identify",
                          str(simdir / "log.csv"), "--machine", str(simdir / "log.profile.toml")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.readline()
    p.stdout.close()          # like `| head -1`
    assert p.wait(60) == 0
    assert p.stderr.read() == b""


def _run(tool: str, *args: str) -> subprocess.CompletedProcess:
    mod = "agent.cli.main" if tool == "loader-agent" else "collector.cli"
    return subprocess.run([sys.executable, "-m", mod, *args], capture_output=True,
                          text=True, timeout=60)


def test_diagnostics_flags_before_and_after_the_subcommand_at_every_depth(tmp_path):
    for where in (["--debug", "pki", "init", "--dir", str(tmp_path / "a")],
                  ["pki", "init", "--dir", str(tmp_path / "b"), "--debug"],
                  ["pki", "--log-level", "ERROR", "init", "--dir", str(tmp_path / "c")]):
        r = _run("fleet-collector", *where)
        assert r.returncode == 0, (where, r.stderr)
    # --debug after a nested subcommand really is --debug: a traceback before the error
    # line, and the same exit status as without it
    r = _run("fleet-collector", "pki", "status", "--dir", str(tmp_path / "none"), "--debug")
    assert r.returncode == 2 and "Traceback" in r.stderr, r.stderr
    line = r.stderr.strip().splitlines()[-1]
    r = _run("fleet-collector", "pki", "status", "--dir", str(tmp_path / "none"))
    assert r.returncode == 2 and r.stderr.startswith("error:") and "Traceback" not in r.stderr
    assert r.stderr.strip() == line


def test_debug_never_changes_an_exit_status(tmp_path):
    """Bad input (2), an internal error (3), an interrupt (130): with and without
    --debug alike (a user error, a bug and Ctrl-C run through shared.cli.run_command)."""
    import argparse

    from shared.cli import run_command
    from shared.errors import UsageError

    def bad(args):
        raise UsageError("bad input")

    def bug(args):
        raise RuntimeError("a bug")

    def stop(args):
        raise KeyboardInterrupt
    for fn, code in ((bad, 2), (bug, 3), (stop, 130)):
        for debug in (False, True):
            args = argparse.Namespace(run=fn, debug=debug, log_level="ERROR")
            assert run_command(args) == code, (fn.__name__, debug)
    r = _run("loader-agent", "--log-level", "DEBUG", "simulate", "--help")
    assert r.returncode == 0


@pytest.mark.parametrize("tool,args,usage", [
    ("fleet-collector", ["sql", "--db", "x.duckdb", "--bogus", "SELECT 1"],
     "fleet-collector sql"),
    ("fleet-collector", ["pki", "issue", "--dir", "p", "--customer", "a", "--machine", "m",
                         "--dayz", "3"], "fleet-collector pki issue"),
    ("loader-agent", ["identify", "log.csv", "--machine", "p.toml", "--sumary"],
     "loader-agent identify"),
])
def test_a_typo_in_a_flag_shows_the_subcommands_usage(tool, args, usage):
    r = _run(tool, *args)
    assert r.returncode == 2, r.stderr
    assert f"usage: {usage}" in r.stderr and f"{usage}: error: unrecognized" in r.stderr


def test_dash_reads_standard_input(simdir, tmp_path):
    log, prof = simdir / "log.csv", simdir / "log.profile.toml"
    direct = cli("identify", str(log), "--machine", str(prof)).stdout
    piped = subprocess.run([sys.executable, "-m", "agent.cli.main", "identify", "-",
                            "--machine", str(prof)], input=log.read_bytes(),
                           capture_output=True, timeout=120)
    assert piped.returncode == 0 and piped.stdout.decode() == direct and direct
    bad = subprocess.run([sys.executable, "-m", "agent.cli.main", "identify", "-",
                          "--machine", str(prof)], input="t,shaft_speed\n0,1\n",
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.startswith("error: <stdin>"), bad.stderr
    from collector.store.db import Store
    Store(tmp_path / "f.duckdb").close()
    r = subprocess.run([sys.executable, "-m", "collector.cli", "sql", "--db",
                        str(tmp_path / "f.duckdb"), "--csv", "-"],
                       input="SELECT 6 * 7 AS answer\n", capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0 and r.stdout.split() == ["answer", "42"], r.stderr


def test_a_simulated_calibration_run_calibrates(tmp_path):
    """docs/calibration.md's procedure on simulated data: `simulate --operator
    calibration` fills buckets from about half to full, so its weighed buckets span the
    40% of max_load that `calibrate` requires; the fit is written with its record."""
    import tomllib
    cli("simulate", "--out", str(tmp_path), "--operator", "calibration", "--mission", "short",
        "--duration", "900", "--seed", "5")
    loads = [float(line.split(",")[2])
             for line in (tmp_path / "log.known.csv").read_text().splitlines()[1:]]
    prof = tomllib.loads((tmp_path / "log.profile.toml").read_text())
    max_load = prof.get("machine", prof)["max_load"]
    assert len(loads) >= 10 and max(loads) - min(loads) >= 0.4 * max_load
    r = cli("calibrate", str(tmp_path / "log.csv"), "--machine",
            str(tmp_path / "log.profile.toml"), "--known", str(tmp_path / "log.known.csv"),
            "--out", str(tmp_path / "cal.toml"))
    fitted = tomllib.loads((tmp_path / "cal.toml").read_text())["load_model"]["fitted"]
    assert fitted["buckets"] == len(loads) and fitted["rmse_t"] < 0.05 * max_load
    assert "leave-one-out" in r.stderr
