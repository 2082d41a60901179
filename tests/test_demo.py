"""The README's first command's job (`python -m tools.demo`), end to end with real
processes: a collector, four replaying agents over Zenoh, a DuckDB file, the profiles.
Run twice into the same directory, as a newcomer does after an upgrade: the second run
is a fresh fleet, not the first run's summaries delivered again."""

from __future__ import annotations

import subprocess
import sys

import duckdb


def _demo(out) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.demo", "--out", str(out),
                           "--duration", "900"], capture_output=True, text=True, timeout=300)


def _cycles(db) -> list[tuple]:
    con = duckdb.connect(str(db), read_only=True)
    try:
        return con.execute("SELECT machine_id, count(*), count(load), count(load_sd) "
                           "FROM cycles GROUP BY 1 ORDER BY 1").fetchall()
    finally:
        con.close()


#: the demo's columns: machine_profile's figure, its scale on the screen and its digits
SHOWN = {"operating_h": ("operating_h", 1, 2), "short %": ("short_share", 100, 1),
         "long %": ("long_share", 100, 1), "cleaning %": ("cleaning_share", 100, 1),
         "idle %": ("idle_share", 100, 1), "loads_per_h": ("loads_per_h", 1, 1),
         "load_mean": ("load_mean", 1, 2), "tonnes_per_h": ("tonnes_per_h", 1, 1),
         "tonnes_per_l": ("tonnes_per_l", 1, 1)}


def _printed_is_the_view(stdout: str, db) -> None:
    """Every figure the demo printed is machine_profile's, to the digits printed; and
    each machine's model matches its name (an L120 rated 6 t, an L90 4.5 t)."""
    lines = stdout.split("usage profile per machine")[1].split("\n\n")[1].splitlines()
    head = lines[0].split()
    assert head[:2] == ["customer", "machine"]
    cols = ["customer", "machine"] + [c for c in SHOWN if c.replace(" %", "") in
                                      lines[0]]
    assert cols[2:] == list(SHOWN), lines[0]
    con = duckdb.connect(str(db), read_only=True)
    try:
        from collector.usage.views import create_views
        create_views(con, temp=True)
        for ln in lines[2:-1]:
            cells = ln.split()
            machine = cells[1]
            for name, text in zip(SHOWN, cells[2:], strict=True):
                fig, scale, digits = SHOWN[name]
                v = con.execute(f"SELECT {fig} FROM machine_profile WHERE machine_id = ?",
                                [machine]).fetchone()[0]
                assert float(text) == round(scale * v, digits), (machine, name, text, v)
        models = dict(con.execute("SELECT machine_id, model FROM machines").fetchall())
    finally:
        con.close()
    assert models == {"L120-ACME-1": "L120S", "L120-ACME-2": "L120S", "L90-GC-1": "L90S",
                      "L90-GC-2": "L90S"}, models


def test_the_demo_twice(tmp_path):
    first = _demo(tmp_path)
    assert first.returncode == 0, first.stderr
    assert "usage profile per machine" in first.stdout
    assert "configuration recommendations" in first.stdout
    rows = _cycles(tmp_path / "fleet.duckdb")
    assert [r[0] for r in rows] == ["L120-ACME-1", "L120-ACME-2", "L90-GC-1", "L90-GC-2"]
    _printed_is_the_view(first.stdout, tmp_path / "fleet.duckdb")
    assert all(n > 0 and loads > 0 and sd == loads for _, n, loads, sd in rows), rows
    for customer in ("acme-quarry", "gravel-co"):
        assert (tmp_path / "reports" / customer / "report.html").stat().st_size > 10_000
    (tmp_path / "agents.log").write_text("")
    again = _demo(tmp_path)
    assert again.returncode == 0, again.stderr
    assert _cycles(tmp_path / "fleet.duckdb") == rows        # the same fleet, once
    assert "sending them again" not in (tmp_path / "agents.log").read_text()
