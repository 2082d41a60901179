"""Red team, third round (issue 29): validation at every boundary. Implausible machine
numbers, calibration maps, time stamps, pattern files and oversized input are refused
with one line naming the file and the key or line; no input gives a traceback."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agent.cycles.patterns import parse_patterns
from agent.cycles.tables import pattern_tables, transition_tables
from agent.delivery.spool import Spool
from collector.store.db import Store
from shared import wire
from shared.errors import PatternError, ProfileError
from shared.profile import load_profile, parse_profile
from tests.conftest import profile_dict
from tests.fleet import free_port
from tests.test_rules import ask, cycle


@pytest.fixture
def store(tmp_path):
    st = Store(tmp_path / "fleet.duckdb")
    yield st
    st.close()


# -- machine numbers: the hello and the profile ----------------------------------------

@pytest.mark.parametrize("max_load", [5e-324, 1e-9, 0.05, 100.5, float("inf")])
def test_a_hello_with_an_implausible_max_load_is_refused(store, max_load):
    """A max_load of 5e-324 t was let in: every fill (load / max_load) became inf in
    cycle_facts, machine_profile, match and the report."""
    r = ask(store, "fleet/acme/m1/hello", wire.Hello(1, "acme", "m1", "L", max_load, "x"))
    assert isinstance(r, wire.Nack) and "max_load" in r.reason, r
    assert store.query("SELECT count(*) FROM machines").rows == [[0]]


def test_fill_stays_finite_at_the_smallest_max_load_let_in(store):
    r = ask(store, "fleet/acme/m1/hello",
            wire.Hello(1, "acme", "m1", "L", wire.HELLO_LOAD_MIN, "x"))
    assert isinstance(r, wire.Ack), r
    r = ask(store, "fleet/acme/m1/ingest", wire.IngestBatch(1, "acme", "m1", [cycle(0)]))
    assert isinstance(r, wire.Ack) and r.stored == 1, r
    assert store.query("SELECT isfinite(fill) FROM cycle_facts").rows == [[True]]


def _profile(machine: dict | None = None, load_model: dict | None = None) -> dict:
    d = profile_dict()
    d["machine"].update(machine or {})
    if load_model is not None:
        d["load_model"] = load_model
    return d


NAN = float("nan")
BAD_PROFILES = [
    (dict(machine={"max_load": 5e-324}), "machine.max_load"),
    (dict(machine={"max_load": 150.0}), "machine.max_load"),
    (dict(machine={"max_load": NAN}), "machine.max_load"),
    (dict(machine={"metres_per_shaft_rad": 1e-300}), "machine.metres_per_shaft_rad"),
    (dict(machine={"metres_per_shaft_rad": 1e6}), "machine.metres_per_shaft_rad"),
    (dict(machine={"metres_per_shaft_rad": NAN}), "machine.metres_per_shaft_rad"),
    # a NaN point: a and b fitted NaN, every load null
    (dict(load_model={"calibration": [[60.0, 0.0], [NAN, 2.0], [180.0, 4.0]]}),
     "load_model.calibration[1]"),
    (dict(load_model={"calibration": [[60.0, 0.0], [120.0, float("inf")]]}),
     "load_model.calibration[1]"),
    (dict(load_model={"calibration": [[-5.0, 0.0], [120.0, 2.0]]}),
     "load_model.calibration[0]"),
    # falling or flat: a fitted 0, every load a constant 2.0 t
    (dict(load_model={"calibration": [[60.0, 0.0], [120.0, 6.0], [180.0, 0.0]]}),
     "load_model.calibration[2]"),
    (dict(load_model={"calibration": [[60.0, 2.0], [120.0, 2.0]]}),
     "load_model.calibration[1]"),
    (dict(load_model={"calibration": [[100.0, 1.0], [100.0, 3.0]]}),
     "load_model.calibration[1]"),
    # the calibration is checked where a and b are given too
    (dict(load_model={"a": 0.03, "b": -1.9, "calibration": [[NAN, 0.0], [1.0, 1.0]]}),
     "load_model.calibration[0]"),
    (dict(load_model={"a": NAN, "b": 0.0}), "load_model.a"),
    (dict(load_model={"a": 0.0, "b": 2.0}), "load_model.a"),
    (dict(load_model={"a": 0.03, "b": float("inf")}), "load_model.b"),
]


@pytest.mark.parametrize("change, key", BAD_PROFILES, ids=[k for _, k in BAD_PROFILES])
def test_an_implausible_profile_is_refused_naming_file_and_key(change, key):
    with pytest.raises(ProfileError) as e:
        parse_profile(_profile(**change), "m.toml")
    msg = str(e.value)
    assert msg.startswith("m.toml: ") and key in msg and "\n" not in msg, msg


def test_a_calibration_in_any_order_that_rises_is_taken():
    p = parse_profile(_profile(load_model={
        "calibration": [[180.0, 4.0], [60.0, 0.0], [120.0, 2.0]]}))
    assert p.load_model.a == pytest.approx(2.0 / 60.0)
    assert p.load_model.load(120.0) == pytest.approx(2.0)



# -- pattern files: caps on size, nesting and states; bounded compile time ------------

def _patterns(*regexes: str, **kw: object) -> dict:
    return {"pattern": [{"kind": f"k{i}", "regex": r, "priority": i, **kw}
                        for i, r in enumerate(regexes)]}


@pytest.mark.parametrize("data, needle", [
    (_patterns("(f|l|b|u|a|d)*" * 500 + "a"), "regex of 7001 characters"),
    (_patterns("(" * 40 + "f" + ")" * 40), "nested 40 deep"),
    (_patterns("f" * 257), "257 event letters"),
    (_patterns(*["f" * 250] * 5), "1250 event letters in all patterns"),
    (_patterns(*["f"] * 65), "65 patterns"),
    (_patterns("f b", pause_max=float("nan")), "'pause_max' must be a number"),
    (_patterns("f b", max_duration=float("inf")), "'max_duration' must be a number"),
    ({"pattern": [{"kind": "x", "regex": "f b", "priority": 10**23}]}, "'priority' must lie"),
    ({"pattern": [{"kind": "x", "regex": "f b", "priority": 1e23}]}, "'priority' must be an"),
    ({"pattern": [{"kind": "x", "regex": "f b", "priority": True}]}, "'priority' must be an"),
], ids=["7KB", "depth", "states", "file-states", "count", "nan", "inf", "prio-int",
        "prio-float", "prio-bool"])
def test_a_pattern_past_the_caps_is_refused_naming_it(data, needle):
    with pytest.raises(PatternError) as e:
        parse_patterns(data, "p.toml")
    assert str(e.value).startswith("p.toml: ") and needle in str(e.value), str(e.value)


def test_compiling_the_largest_patterns_let_in_is_quick():
    """Four patterns of 253 states each, dense (every state follows every other), with
    edits: the skip tables listed each state once per letter skipped (the cube of the
    states: 16 million entries a pattern, seconds and gigabytes); 256 letters in a row
    took the distance search a pass per letter (20 000 took 45 s)."""
    dense = "(f|l|b|u|a|d)*" * 42 + "a"
    t0 = time.monotonic()
    pats = parse_patterns(_patterns(*[dense] * 4, max_edits=2), "p.toml")
    pattern_tables(pats)
    chain = parse_patterns(_patterns("f" * 256), "p.toml")[0].automaton
    assert time.monotonic() - t0 < 3.0
    assert chain.to_accept[:3] == (256, 255, 254) and chain.to_accept[-1] == 0
    step, skip = transition_tables(pats[:1])
    assert max(len(v) for row in skip[0] for v in row.values()) <= 253


# -- no input gives a traceback: exit 2, one error line, bounded time ------------------

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
#: s: what each bad input may cost at most (the attacks ran for minutes, or for ever)
BOUND = 30.0


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """A dir of hostile inputs beside a small simulated log: CSV, candump, MDF4."""
    d = tmp_path_factory.mktemp("inputs")
    for fmt in ("candump", "mf4"):
        subprocess.run([PY, "-m", "agent.cli.main", "simulate", "--out", str(d / fmt),
                        "--duration", "60", "--seed", "3", "--format", fmt],
                       cwd=ROOT, check=True, capture_output=True, timeout=120)
    can = d / "candump"
    csv_lines = (can / "log.csv").read_text().splitlines()
    frames = (can / "log.log").read_text().splitlines()[:2000]
    frame = frames[-1].split(" ", 1)[1]
    (d / "stamp.log").write_text("\n".join(frames + [f"(1e300) {frame}"]) + "\n")
    (d / "gap.log").write_text("\n".join(frames + [f"(100000000.000000) {frame}"]) + "\n")
    row = csv_lines[300].split(",", 1)[1]
    (d / "stamp.csv").write_text("\n".join(csv_lines[:300] + [f"1e300,{row}"]) + "\n")
    (d / "gap.csv").write_text("\n".join(csv_lines[:300] + [f"100000000,{row}"]) + "\n")
    head = csv_lines[:6]
    (d / "field.csv").write_text("\n".join(head[:-1] + [head[-1].rsplit(",", 1)[0] + ","
                                                      + "x" * 20_000_000]) + "\n")
    (d / "stdin.csv").write_text("\n".join(csv_lines[:50]) + "\n")
    rnd = random.Random(29)
    (d / "random-stdin.csv").write_bytes(csv_lines[0].encode() + b"\n" + bytes(
        rnd.getrandbits(8) for _ in range(64 * 1024)))
    (d / "cr-stdin.csv").write_bytes("\n".join(csv_lines[:50]).encode() + b"\n1,2\r3,4\n")
    (d / "gap-stdin.csv").write_text("\n".join(csv_lines[:50] + [f"100000000,{row}"]) + "\n")

    def pattern(regex: str, priority: str = "30") -> str:
        return f'[[pattern]]\nkind = "x"\nregex = "{regex}"\npriority = {priority}\n'
    (d / "star.toml").write_text(pattern("(f|l|b|u|a|d)*" * 500 + "a"))       # 7 KB
    (d / "deep.toml").write_text(pattern("(" * 50_000 + "f" + ")" * 50_000))
    (d / "deep-short.toml").write_text(pattern("(" * 600 + "f" + ")" * 600))
    (d / "prio.toml").write_text(pattern("f l+ b u", "1e23"))
    (d / "prio-int.toml").write_text(pattern("f l+ b u", str(10**23)))
    (d / "fff.toml").write_text(pattern("f" * 20_000))
    (d / "fff-short.toml").write_text(pattern("f " * 400))
    profile = (can / "log.profile.toml").read_text()
    (d / "deep-profile.toml").write_text(profile + "\n[load_model.fitted]\nx = "
                                         + "[" * 10_000 + "]" * 10_000 + "\n")
    (d / "tiny-profile.toml").write_text(profile.replace(
        "max_load = ", "max_load = 5e-324 #"))
    (d / "nan-profile.toml").write_text(profile.replace("calibration = [[",
                                                        "calibration = [[nan, 0.0], ["))
    mdf = d / "mf4" / "mdf-mapping.toml"
    (d / "map-ref.toml").write_text(mdf.read_text().replace('"TransOutputShaftSpeed"',
                                                            '"NoSuch"'))
    (d / "map-key.toml").write_text(mdf.read_text().replace('{ channel = "Gear" }',
                                                            '{ chanel = "Gear" }'))
    catalog = (ROOT / "collector" / "usage" / "catalog.toml").read_text()
    (d / "weight.toml").write_text(catalog.replace("weight = 90", "weight = 1e999", 1))
    st = Store(d / "fleet.duckdb")            # a customer's machine with cycles to match
    st.upsert_machine(wire.Hello(wire.SCHEMA_VERSION, "acme", "m1", "L", 6.0, "t"), 0.0)
    st.insert_cycles([("acme", "m1", cycle(i)) for i in range(3)], time.time())
    st.close()
    for cmd in (["init"], ["issue", "--customer", "acme", "--machine", "m1"]):
        subprocess.run([PY, "-m", "collector.cli.main", "pki", *cmd, "--dir", str(d / "pki")],
                       cwd=ROOT, check=True, capture_output=True, timeout=60)
    # a spool that has met a collector: run --stdin reads at once
    sp = Spool(d / "spool", load_profile(can / "log.profile.toml").id, "acme")
    sp.sync(-1)
    sp.close()
    return d


def _agent(*args: str) -> list[str]:
    return [PY, "-m", "agent.cli.main", *args]


def _collector(*args: str) -> list[str]:
    return [PY, "-m", "collector.cli.main", *args]


def _without_cryptography(*args: str) -> list[str]:
    """A collector whose install lacks the [office] extra (cryptography)."""
    return [PY, "-c", "import sys; sys.modules['cryptography'] = None; "
            "from collector.cli.main import main; sys.exit(main(sys.argv[1:]))", *args]


def _identify(log: str, *extra: str, profile: str = "candump/log.profile.toml") -> list[str]:
    return _agent("identify", log, "--machine", profile, "--dbc", "candump/loader.dbc",
                  "--can-map", "candump/can-mapping.toml", *extra)


def _replay(log: str) -> list[str]:
    return _agent("replay", log, "--machine", "candump/log.profile.toml", "--customer",
                  "acme", "--connect", "tcp/127.0.0.1:1", "--spool", "spool", "--timeout",
                  "5", "--dbc", "candump/loader.dbc", "--can-map", "candump/can-mapping.toml")


def _run_stdin() -> list[str]:
    return _agent("run", "--stdin", "--machine", "candump/log.profile.toml", "--customer",
                  "acme", "--connect", "tcp/127.0.0.1:1", "--spool", "spool", "--drain", "0")


#: (id, command line in the inputs dir, what stdin holds: bytes or a file of the dir)
BAD_INPUTS: list[tuple[str, list[str], bytes | str | None]] = [
    ("can-stamp-1e300", _identify("stamp.log"), None),
    ("can-gap-1e8", _identify("gap.log"), None),
    ("replay-can-stamp-1e300", _replay("stamp.log"), None),
    ("replay-can-gap-1e8", _replay("gap.log"), None),
    ("csv-stamp-1e300", _identify("stamp.csv"), None),
    ("csv-gap-1e8", _identify("gap.csv"), None),
    ("csv-field-20MB", _identify("field.csv"), None),
    ("patterns-7KB-stars", _identify("candump/log.csv", "--patterns", "star.toml"), None),
    ("patterns-50000-deep", _identify("candump/log.csv", "--patterns", "deep.toml"), None),
    ("patterns-600-deep", _identify("candump/log.csv", "--patterns", "deep-short.toml"),
     None),
    ("patterns-priority-1e23", _identify("candump/log.csv", "--patterns", "prio.toml"), None),
    ("patterns-priority-10**23", _identify("candump/log.csv", "--patterns", "prio-int.toml"),
     None),
    ("patterns-20000-f", _identify("candump/log.csv", "--patterns", "fff.toml"), None),
    ("patterns-400-f", _identify("candump/log.csv", "--patterns", "fff-short.toml"), None),
    ("profile-10000-deep", _identify("candump/log.csv", profile="deep-profile.toml"), None),
    ("profile-max_load-5e-324", _identify("candump/log.csv", profile="tiny-profile.toml"),
     None),
    ("profile-nan-calibration", _identify("candump/log.csv", profile="nan-profile.toml"),
     None),
    ("mdf-missing-time-channel", _agent("identify", "mf4/log.mf4", "--machine",
                                        "mf4/log.profile.toml", "--mdf-map", "map-ref.toml"),
     None),
    ("mdf-entry-without-channel", _agent("identify", "mf4/log.mf4", "--machine",
                                         "mf4/log.profile.toml", "--mdf-map", "map-key.toml"),
     None),
    ("stdin-random-bytes", _run_stdin(), "random-stdin.csv"),
    ("stdin-carriage-return", _run_stdin(), "cr-stdin.csv"),
    ("stdin-50MB-one-line", _run_stdin(), b"t," + b"9" * 50_000_000),
    ("stdin-gap-1e8", _run_stdin(), "gap-stdin.csv"),
    ("replay-batch-0", _replay("candump/log.csv") + ["--batch", "0"], None),
    ("replay-timeout-nan", _replay("candump/log.csv")[:-6] + ["--timeout", "nan"], None),
    ("run-speed-inf", _agent("run", "--realtime", "candump/log.csv", "--speed", "inf",
                             *_run_stdin()[5:]), None),
    ("run-cycle-ring-nan", _run_stdin() + ["--cycle-ring", "nan"], "stdin.csv"),
    ("pki-days-1e8", _collector("pki", "issue", "--dir", "pki", "--customer", "acme",
                                "--machine", "m2", "--days", "100000000"), None),
    ("fetch-cycle-seq-1e23", _collector("fetch-cycle", "--machine", "m1", "--seq",
                                        "99999999999999999999999", "--out", "c.parquet",
                                        "--connect", "{router}", "--timeout", "2"), None),
    ("match-weight-1e999", _collector("match", "--db", "fleet.duckdb", "--customer", "acme",
                                      "--catalog", "weight.toml"), None),
    ("pki-init-without-office-extra", _without_cryptography("pki", "init", "--dir", "pki2"),
     None),
    ("pki-status-without-office-extra", _without_cryptography("pki", "status", "--dir",
                                                              "pki"), None),
    ("pki-issue-without-office-extra", _without_cryptography(
        "pki", "issue", "--dir", "pki", "--customer", "acme", "--machine", "m3"), None),
    ("pki-revoke-without-office-extra", _without_cryptography(
        "pki", "revoke", "--dir", "pki", "--customer", "acme", "--machine", "m1"), None),
]


@pytest.fixture(scope="module")
def router():
    """A Zenoh router on a free loopback port for a tool to reach (no scouting, no
    gossip: shared/zconfig.py), nothing answering on it."""
    import zenoh

    from shared.zconfig import collector_config
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(collector_config([ep])):
        yield ep


@pytest.mark.parametrize("argv, stdin", [c[1:] for c in BAD_INPUTS],
                         ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_is_one_error_line_and_exit_2_in_bounded_time(inputs, router, argv, stdin):
    argv = [a.replace("{router}", router) for a in argv]
    if isinstance(stdin, str):
        stdin = (inputs / stdin).read_bytes()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.monotonic()
    r = subprocess.run(argv, cwd=inputs, input=stdin if stdin is not None else b"",
                       capture_output=True, timeout=BOUND + 30, env=env)
    took = time.monotonic() - t0
    err = r.stderr.decode("utf-8", "replace")
    assert "Traceback" not in err, err[-2000:]
    errors = [line for line in err.splitlines() if "error:" in line]
    assert r.returncode == 2, (r.returncode, err[-2000:])
    assert len(errors) == 1 and err.rstrip().splitlines()[-1] == errors[0], err[-2000:]
    assert took < BOUND, f"{took:.1f} s"
