"""`loader-agent simulate --format`: the simulated log as a CAN log (candump, ASC, BLF)
or an MDF4 file, written with what reads it back, gives the cycles of its CSV."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytest.importorskip("can")
pytest.importorskip("cantools")
pytest.importorskip("asammdf")


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agent.cli.main", *args],
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("fmt", ["candump", "asc", "blf", "mf4"])
def test_each_format_reads_back_to_the_cycles_of_the_csv(fmt, tmp_path):
    out = tmp_path / fmt
    r = _cli("simulate", "--out", str(out), "--format", fmt, "--duration", "900",
             "--rate", "50", "--seed", "11", "--mission", "mixed")
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if "read it with" in x)
    cmd = line.split("read it with loader-agent ", 1)[1].split()
    assert cmd[0] == "identify" and cmd[1].endswith({"candump": ".log", "asc": ".asc",
                                                     "blf": ".blf", "mf4": ".mf4"}[fmt])
    got = _cli(*cmd)
    assert got.returncode == 0, got.stderr
    ref = _cli("identify", str(out / "log.csv"), "--machine", str(out / "log.profile.toml"))
    a = [json.loads(x) for x in ref.stdout.splitlines()]
    b = [json.loads(x) for x in got.stdout.splitlines()]
    assert len(a) >= 15
    assert [c["kind"] for c in b] == [c["kind"] for c in a]
    for x, y in zip(a, b, strict=True):      # the resampling's hold: half a second
        assert abs(x["start"] - y["start"]) < 0.6 and abs(x["end"] - y["end"]) < 0.6


@pytest.mark.parametrize("fmt", ["blf", "mf4"])
def test_convert_makes_the_sensor_log_its_source_identifies_as(fmt, tmp_path):
    """`convert` a CAN (BLF) or MDF4 log into CSV and Parquet: each identifies to the
    very cycles of the source, and reads as the contract's columns in their order."""
    out = tmp_path / fmt
    r = _cli("simulate", "--out", str(out), "--format", fmt, "--duration", "300",
             "--rate", "50", "--seed", "12")
    assert r.returncode == 0, r.stderr
    cmd = next(x for x in r.stdout.splitlines() if "read it with" in x) \
        .split("read it with loader-agent ", 1)[1].split()
    src = _cli(*cmd)
    assert src.returncode == 0 and src.stdout, src.stderr
    i = cmd.index("--machine")
    reading = cmd[1:i] + cmd[i + 2:]                  # the log and its --dbc/--mdf-map
    for suffix in (".csv", ".parquet"):
        conv = tmp_path / f"conv{suffix}"
        c = _cli("convert", *reading, "--out", str(conv))
        assert c.returncode == 0 and c.stderr.startswith(f"wrote {conv}: "), c.stderr
        got = _cli("identify", str(conv), "--machine", str(out / "log.profile.toml"))
        assert got.returncode == 0 and got.stdout == src.stdout, got.stderr
    import duckdb
    head = duckdb.sql(f"SELECT * FROM '{tmp_path / 'conv.csv'}' LIMIT 1").columns
    assert head[:8] == ["t", "shaft_speed", "direction", "gear", "lift_angle", "tilt_angle",
                        "ls_pressure", "fuel_rate"]
    # an existing file is kept, the wrong suffix and the source itself refused
    again = _cli("convert", *reading, "--out", str(tmp_path / "conv.csv"))
    assert again.returncode == 2 and "exists (--force replaces it)" in again.stderr
    bad = _cli("convert", str(out / "log.csv"), "--out", str(tmp_path / "x.txt"))
    assert bad.returncode == 2 and "a .csv or .parquet file" in bad.stderr
    same = _cli("convert", str(out / "log.csv"), "--out", str(out / "log.csv"), "--force")
    assert same.returncode == 2 and "is the log being read" in same.stderr
