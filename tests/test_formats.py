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
