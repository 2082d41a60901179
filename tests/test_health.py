"""The sensor-health rules (agent/health.py, docs/health.md): each rule pinned at its
threshold on hand-built signals (a finding just past it, none just short of it, so a
threshold that moves fails one side), chunk invariance, a parked machine never stuck,
and the findings reaching the cycles, the summary and the command line."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.health import Health
from agent.identifier import Identifier
from agent.simulate.faults import FAULTS, apply_fault, parse_fault
from agent.simulate.generate import Scenario, simulate
from agent.summary import format_summary, summarize
from shared.errors import ProfileError, UsageError
from shared.profile import HealthParams, LoadModel, MachineProfile, dump_profile, parse_profile
from shared.signals import COLUMNS, Samples
from tests.conftest import profile_of

HZ = 10.0
MPS = 0.03   # metres_per_shaft_rad of the hand-built machine
PROFILE = MachineProfile(id="m1", model="test", max_load=5.0, metres_per_shaft_rad=MPS,
                         load_model=LoadModel(a=0.02, b=0.0))


def working(duration: float, **over: np.ndarray | float) -> dict[str, np.ndarray]:
    """A machine at work, every signal moving in each 10 s window, all well inside every
    bound; ``over``: columns replaced (an array, or a constant)."""
    t = np.arange(0.0, duration, 1 / HZ)
    v = 2.0 * np.abs(np.sin(2 * np.pi * t / 16))                 # m/s, within gear 1
    cols = {"t": t, "shaft_speed": v / MPS, "direction": np.ones_like(t),
            "gear": np.ones_like(t),
            "lift_angle": 20 * np.sin(2 * np.pi * t / 9),
            "tilt_angle": 30 * np.sin(2 * np.pi * t / 7),
            "ls_pressure": 120 + 80 * np.sin(2 * np.pi * t / 8),
            "fuel_rate": 20 + 6 * np.sin(2 * np.pi * t / 6)}
    for k, x in over.items():
        cols[k] = np.broadcast_to(np.asarray(x, dtype=float), t.shape).copy()
    return cols


def findings(cols: dict[str, np.ndarray], profile: MachineProfile = PROFILE,
             chunks: list[int] | None = None, **health: object):
    if health:
        profile = msgspec.structs.replace(
            profile, health=msgspec.structs.replace(profile.health, **health))
    s = Samples.from_columns(cols)
    h = Health(profile)
    if chunks is None:
        h.update(s)
    else:
        edges = sorted({0, len(s), *[c % (len(s) + 1) for c in chunks]})
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            h.update(s.slice(a, b))
    h.flush()
    return h.findings


def kinds(fs) -> set[tuple[str, str]]:
    return {(f.signal, f.fault) for f in fs}


#: the documented defaults (docs/machine-profile.md), written out: the tests below put
#: each rule at its threshold from these, so a default that moves fails them
P = SimpleNamespace(
    window=10.0, fuel_work=2.0, idle_factor=1.25, idle_max=8.0, work_signals=2,
    lift_move=3.0, tilt_move=6.0, pressure_move=30.0, speed_move=0.5,
    work_time=150.0, lift_span=15.0, tilt_span=20.0, pressure_span=60.0, fuel_span=4.0,
    speed_span=1.0, flat_share=0.05, angle_max=100.0, pressure_min=-5.0,
    pressure_max=600.0, fuel_max=400.0, speed_max=15.0, out_windows=3,
    gear_speed=(4.5, 8.0, 12.0, 15.0), lift_rate=40.0, lift_step=3.0, tilt_rate=150.0,
    tilt_step=10.0, speed_rate=6.0, speed_step=1.0, spikes=3, spike_time=300.0,
    dropout_share=0.2, dropout_time=300.0, fill_tilt=20.0, fill_lift=-10.0, fills=4,
    reverse_share=0.7)


def test_healthy_working_machine_has_no_findings():
    assert findings(working(1200)) == []


# -- flat and range -------------------------------------------------------------------

def test_flat_after_work_time_of_work_not_before():
    # lift stuck from the start: flagged once work_time s of work have passed
    w = P.window
    assert kinds(findings(working(P.work_time - w, lift_angle=5.0))) == set()
    fs = findings(working(P.work_time + w, lift_angle=5.0))
    assert kinds(fs) == {("lift_angle", "flat")}
    assert fs[0].start == 0.0 and fs[0].end is None


@pytest.mark.parametrize("col,key,centre", [
    ("lift_angle", "lift_span", 30.0), ("tilt_angle", "tilt_span", 30.0),
    ("ls_pressure", "pressure_span", 150.0), ("fuel_rate", "fuel_span", 20.0),
    ("shaft_speed", "speed_span", 2.0)])
def test_span_threshold(col, key, centre):
    """A signal spanning just less than its *_span over the work is `range`, just more
    is healthy (the other signals keep working)."""
    need = getattr(P, key)
    t = np.arange(0.0, 400.0, 1 / HZ)
    scale = 1 / MPS if col == "shaft_speed" else 1.0

    def with_span(span):
        x = (centre + span / 2 * np.sin(2 * np.pi * t / 40)) * scale
        return working(400.0, **{col: x})
    assert ("range" in {f.fault for f in findings(with_span(0.9 * need)) if f.signal == col})
    assert [f for f in findings(with_span(1.1 * need)) if f.signal == col] == []


def test_flat_share_splits_flat_from_range():
    t = np.arange(0.0, 400.0, 1 / HZ)

    def lift(span):
        return findings(working(400.0, lift_angle=30 + span / 2 * np.sin(t)))
    share = P.flat_share * P.lift_span
    assert kinds(lift(0.9 * share)) == {("lift_angle", "flat")}
    assert kinds(lift(1.1 * share)) == {("lift_angle", "range")}


def test_unit_hint_makes_a_small_span_range():
    fs = findings(working(400.0, lift_angle=working(400.0)["lift_angle"] * math.pi / 180))
    assert kinds(fs) == {("lift_angle", "range")} and "radians" in fs[0].detail


@pytest.mark.parametrize("idle,work,expect", [
    (4.0, 4.0 * P.idle_factor * 0.95, set()),
    (4.0, 4.0 * P.idle_factor * 1.05, {("lift_angle", "flat")}),
    (1.0, P.fuel_work * 0.95, set()),
    (1.0, P.fuel_work * 1.05, {("lift_angle", "flat")})])
def test_idle_engine_is_not_work(idle, work, expect):
    """The engine works above idle_factor x its idle (the lowest window mean seen), and
    above fuel_work whatever the idle; a stuck lift is judged only then."""
    t = working(400.0)["t"]
    fuel = np.where(t < 30, idle, work) + 2.5 * np.sin(2 * np.pi * t / 5) * (t >= 30)
    cols = working(400.0, lift_angle=5.0, fuel_rate=fuel)
    assert kinds(findings(cols)) == expect


@pytest.mark.parametrize("work,expect", [(P.idle_max * P.idle_factor * 0.95, set()),
                                         (P.idle_max * P.idle_factor * 1.05,
                                          {("lift_angle", "flat")})])
def test_idle_is_at_most_idle_max(work, expect):
    t = working(400.0)["t"]
    cols = working(400.0, lift_angle=5.0, fuel_rate=work + 2.5 * np.sin(2 * np.pi * t / 5))
    assert kinds(findings(cols)) == expect


def test_work_needs_other_signals_moving():
    # lift stuck; only the tilt moves of the others: not work (work_signals 2)
    cols = working(400.0, lift_angle=5.0, ls_pressure=150.0, shaft_speed=0.0)
    assert ("lift_angle", "flat") not in kinds(findings(cols))
    assert ("lift_angle", "flat") in kinds(findings(cols, work_signals=1))


@pytest.mark.parametrize("col,key,stuck,other", [
    ("lift_angle", "lift_move", "tilt_angle", "ls_pressure"),
    ("tilt_angle", "tilt_move", "lift_angle", "ls_pressure"),
    ("ls_pressure", "pressure_move", "lift_angle", "tilt_angle"),
    ("shaft_speed", "speed_move", "lift_angle", "tilt_angle")])
def test_moving_thresholds(col, key, stuck, other):
    """A window's range (the speed: its top) just above *_move counts the signal as
    moving, showing work for a stuck one; just below it does not. Every 150 s the
    signal also takes a big step, so that over the log it spans what a healthy one does."""
    t = np.arange(0.0, 400.0, 1 / HZ)
    move = getattr(P, key)
    step = (t % 150.0) < 10.0
    parked = {"lift_angle": 5.0, "tilt_angle": 5.0, "ls_pressure": 150.0, "shaft_speed": 0.0}
    parked.pop(other)

    def run(k):
        if col == "shaft_speed":
            x = (move * k * np.abs(np.sin(2 * np.pi * t / 3)) + 2.0 * step) / MPS
        else:
            x = 40.0 * ((t % 300.0) > 150.0) + move * k / 2 * np.sin(2 * np.pi * t / 3)
            x = x + (150.0 if col == "ls_pressure" else 0.0)
        return kinds(findings(working(400.0, **{**parked, col: x})))
    assert (stuck, "flat") in run(1.1)
    assert (stuck, "flat") not in run(0.9)


# -- bounds and gear ------------------------------------------------------------------

@pytest.mark.parametrize("col,key", [("ls_pressure", "pressure_max"),
                                     ("ls_pressure", "pressure_min"),
                                     ("fuel_rate", "fuel_max"),
                                     ("lift_angle", "angle_max"),
                                     ("shaft_speed", "speed_max")])
def test_bounds(col, key):
    bound = getattr(P, key)
    scale, extra = (1 / MPS, {"gear": 4.0}) if col == "shaft_speed" else (1.0, {})

    def faults(x):
        return {f for s, f in kinds(findings(working(300.0, **extra, **{col: x * scale})))
                if s == col}
    assert "range" not in faults(bound * 0.95)
    assert "range" in faults(bound * 1.05)


def test_out_windows_in_a_row():
    t = working(300.0)["t"]
    n = P.out_windows
    for k, expect in ((n - 1, False), (n, True)):
        p = np.where((t >= 100) & (t < 100 + k * P.window), 700.0, 150 + 50 * np.sin(t))
        assert (("ls_pressure", "range") in kinds(findings(working(300.0, ls_pressure=p)))) \
            is expect


def test_gear_speed():
    top = P.gear_speed[0]
    for v, expect in ((top * 0.97, False), (top * 1.03, True)):
        cols = working(300.0, shaft_speed=v / MPS + np.sin(working(300.0)["t"]))
        assert (("shaft_speed", "gear") in kinds(findings(cols))) is expect


# -- spikes, dropouts -----------------------------------------------------------------

def _spiky(n_spikes: int, height: float, col: str = "lift_angle") -> dict[str, np.ndarray]:
    t = working(600.0)["t"]
    base = {"lift_angle": 10.0, "tilt_angle": 10.0, "shaft_speed": 1.0}[col]
    cols = working(600.0, **{col: base + 0.01 * np.sin(t / 30)})
    x = cols[col]
    for k in range(n_spikes):
        x[1000 + 600 * k] += height    # up and back: two jumps each
    if col == "shaft_speed":
        cols[col] = x / MPS
    return cols


@pytest.mark.parametrize("col,rate,step", [("lift_angle", "lift_rate", "lift_step"),
                                           ("tilt_angle", "tilt_rate", "tilt_step"),
                                           ("shaft_speed", "speed_rate", "speed_step")])
@pytest.mark.parametrize("hz", [10.0, 1.0])
def test_spike_threshold(col, rate, step, hz):
    """A jump just above rate x dt + step is a spike, just below is not (at two rates,
    so the rate and the step are each pinned)."""
    dt = 1 / HZ
    jump = getattr(P, rate) * dt + getattr(P, step)
    cols_lo, cols_hi = _spiky(3, jump * 0.96, col), _spiky(3, jump * 1.04, col)
    if hz != HZ:
        # the same at 1 Hz: every 10th row, the spikes moved onto it
        k = int(HZ / hz)
        jump = getattr(P, rate) * k * dt + getattr(P, step)
        cols_lo, cols_hi = (_spiky(3, jump * f, col) for f in (0.96, 1.04))
        keep = np.zeros(len(cols_lo["t"]), dtype=bool)
        keep[::k] = True
        for c in (cols_lo, cols_hi):
            for name in c:
                c[name] = c[name][keep]
    assert (col, "spike") not in kinds(findings(cols_lo))
    assert (col, "spike") in kinds(findings(cols_hi))


def test_spike_count():
    # one spike is two jumps (there and back); spikes=3 jumps within spike_time
    assert ("lift_angle", "spike") not in kinds(findings(_spiky(1, 80.0)))
    assert ("lift_angle", "spike") in kinds(findings(_spiky(2, 80.0)))
    fs = findings(_spiky(2, 80.0), spikes=5)
    assert ("lift_angle", "spike") not in kinds(fs)
    # exactly `spikes` jumps: a spike (there and back) and a step that stays
    cols = _spiky(1, 80.0)
    cols["lift_angle"][2000:] += 60.0
    assert ("lift_angle", "spike") in kinds(findings(cols))
    assert ("lift_angle", "spike") not in kinds(findings(_spiky(1, 80.0)))


def test_spike_time():
    cols = working(1200.0, lift_angle=10.0 + np.sin(working(1200.0)["t"] / 30))
    gap = P.spike_time + 2 * P.window     # two spikes further apart than the span
    cols["lift_angle"][1000] += 80
    cols["lift_angle"][1000 + int(gap * HZ)] += 80
    assert ("lift_angle", "spike") not in kinds(findings(cols))
    assert ("lift_angle", "spike") in kinds(findings(cols, spike_time=gap + 3 * P.window))
    # two spikes 3 windows less than spike_time apart: within it
    cols = working(1200.0, lift_angle=10.0 + np.sin(working(1200.0)["t"] / 30))
    cols["lift_angle"][1000] += 80
    cols["lift_angle"][1000 + int((P.spike_time - 3 * P.window) * HZ)] += 80
    assert ("lift_angle", "spike") in kinds(findings(cols))


def test_dropout_share():
    for per50, expect in ((9, False), (11, True)):     # 18% and 22% of the readings
        cols = working(600.0)
        cols["ls_pressure"][(np.arange(len(cols["t"])) % 50) < per50] = np.nan
        assert (("ls_pressure", "dropout") in kinds(findings(cols))) is expect


def test_dropout_time():
    """A burst of L s with no reading is L / dropout_time of the span: a finding above
    dropout_share (60 s of 300), none below."""
    for burst, expect in ((56.0, False), (64.0, True)):
        cols = working(900.0)
        t = cols["t"]
        cols["ls_pressure"][(t >= 400.0) & (t < 400.0 + burst)] = np.nan
        assert (("ls_pressure", "dropout") in kinds(findings(cols))) is expect


# -- sign -----------------------------------------------------------------------------

def _fills(n_fwd: int, n_rev: int, top: float = 40.0,
           boom: float = -30.0) -> dict[str, np.ndarray]:
    """Fills every 30 s (tilt from -40 to ``top`` with the boom at ``boom``), each made
    moving forward or in reverse."""
    n = n_fwd + n_rev
    cols = working(30.0 * n + 5)
    t = cols["t"]
    phase = t % 30.0
    cols["tilt_angle"] = np.interp(phase, [0, 10, 30], [-40, top, -40])
    cols["lift_angle"] = np.interp(phase, [0, 12, 21, 30], [boom, boom, 15, boom])
    k = (t // 30).astype(int)
    cols["direction"] = np.where(k < n_rev, -1.0, 1.0)
    return cols


def test_reverse_share():
    # 4 fills (the default): 3 of them reversing (75%) is inverted, 2 (50%) is not
    assert ("direction", "sign") in kinds(findings(_fills(1, 3)))
    assert ("direction", "sign") not in kinds(findings(_fills(2, 2)))
    # over 10 fills: 7 reversing is not above the share, 8 is
    assert ("direction", "sign") not in kinds(findings(_fills(3, 7), fills=10))
    assert ("direction", "sign") in kinds(findings(_fills(2, 8), fills=10))


def test_what_a_fill_is():
    """A fill rolls the bucket back across fill_tilt with the boom below fill_lift."""
    sign = ("direction", "sign")
    assert sign in kinds(findings(_fills(0, 6, top=P.fill_tilt + 2)))
    assert sign not in kinds(findings(_fills(0, 6, top=P.fill_tilt - 2)))
    assert sign in kinds(findings(_fills(0, 6, boom=P.fill_lift - 1)))
    assert sign not in kinds(findings(_fills(0, 6, boom=P.fill_lift + 1)))


def test_fills_counted():
    assert ("direction", "sign") not in kinds(findings(_fills(0, P.fills - 1)))
    assert ("direction", "sign") in kinds(findings(_fills(0, P.fills)))


# -- never stuck when parked ----------------------------------------------------------

@pytest.mark.parametrize("fuel", [0.0, 3.5])
def test_parked_machine_is_never_stuck(fuel):
    cols = working(3600.0, shaft_speed=0.0, lift_angle=-35.0, tilt_angle=2.0,
                   ls_pressure=25.0, fuel_rate=fuel)
    assert findings(cols) == []


# -- streaming ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def faulty():
    sim = simulate(Scenario("health", "beginner", "gravel", "short", duration=900,
                            rate_hz=20, seed=3))
    cols = {k: np.array(v, copy=True) for k, v in sim.columns.items() if k in COLUMNS}
    apply_fault(cols, "lift_spikes", 100.0)
    apply_fault(cols, "pressure_dropout", 200.0)
    apply_fault(cols, "tilt_stuck", 500.0)
    return cols, profile_of(sim)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cuts=st.lists(st.integers(0, 18000), max_size=12))
def test_any_chunking_gives_the_same_findings(faulty, cuts):
    cols, profile = faulty
    whole = findings(cols, profile)
    assert len(kinds(whole)) >= 3
    assert findings(cols, profile, chunks=cuts) == whole


def test_one_sample_chunks_and_reset(faulty):
    cols, profile = faulty
    short = {k: v[:6000] for k, v in cols.items()}
    whole = findings(short, profile)
    assert findings(short, profile, chunks=list(range(0, 6000, 1))[:3000] +
                    list(range(3000, 6000, 7))) == whole
    h = Health(profile)
    h.update(Samples.from_columns(short))
    h.reset()
    h.update(Samples.from_columns(short).slice(0, 0))
    assert h.flush() == [] and h.findings == []


# -- what the findings do -------------------------------------------------------------

@pytest.fixture(scope="module")
def dead_pressure():
    sim = simulate(Scenario("dead", "experienced", "gravel", "short", duration=1200,
                            rate_hz=10, seed=4))
    cols = {k: np.array(v, copy=True) for k, v in sim.columns.items()}
    apply_fault(cols, "pressure_zero", 300.0)
    s = Samples.from_columns({k: cols[k].astype(float) for k in COLUMNS})
    ident = Identifier(profile_of(sim))
    cycles = ident.update(s) + ident.flush()
    return s, ident, cycles


def test_loads_after_the_pressure_died_are_null(dead_pressure):
    s, ident, cycles = dead_pressure
    (f,) = ident.findings
    assert (f.signal, f.fault) == ("ls_pressure", "flat")
    raised_by = f.start + P.work_time + 6 * P.window
    late = [c for c in cycles if c.kind.endswith("loading") and c.start > raised_by]
    assert late and all(c.load is None and c.load_sd is None and c.pressure is None
                        and "ls_pressure" in c.suspect for c in late)
    early = [c for c in cycles if c.kind.endswith("loading") and c.end < f.start]
    assert early and all(c.load is not None and c.suspect == [] for c in early)
    sm = summarize(s, cycles, ident.findings)
    assert sm.loads_unknown >= len(late) and sm.loads_weighed >= len(early)
    text = format_summary(sm)
    assert text.startswith("SENSOR HEALTH: 1 finding") and "load unknown" in text
    assert "count the weighed only" in text


def test_fuel_finding_nulls_tonnes_per_litre():
    sim = simulate(Scenario("fuel", "experienced", "gravel", "short", duration=900,
                            rate_hz=10, seed=6))
    cols = {k: np.array(v, copy=True) for k, v in sim.columns.items()}
    apply_fault(cols, "fuel_lps", 100.0)
    s = Samples.from_columns({k: cols[k].astype(float) for k in COLUMNS})
    ident = Identifier(profile_of(sim))
    cycles = ident.update(s) + ident.flush()
    assert ("fuel_rate", "range") in kinds(ident.findings)
    assert summarize(s, cycles, ident.findings).tonnes_per_litre is None
    assert summarize(s, cycles).tonnes_per_litre is not None


def _identified(fault: str, mission: str = "short", seed: int = 6):
    sim = simulate(Scenario("f", "experienced", "gravel", mission, duration=1200,
                            rate_hz=10, seed=seed))
    cols = {k: np.array(v, copy=True) for k, v in sim.columns.items()}
    apply_fault(cols, fault, 300.0)
    s = Samples.from_columns({k: cols[k].astype(float) for k in COLUMNS})
    ident = Identifier(profile_of(sim))
    return ident, ident.update(s) + ident.flush()


def test_loads_in_mpa_are_null_not_a_tenth():
    """Pressure in MPa still gives loads (near 0 t) unless the finding nulls them."""
    ident, cycles = _identified("pressure_mpa")
    (f,) = [f for f in ident.findings if f.signal == "ls_pressure"]
    late = [c for c in cycles if c.kind.endswith("loading") and c.start > f.start + 400]
    assert len(late) >= 5 and all(c.load is None and "ls_pressure" in c.suspect
                                  for c in late)


def test_distance_null_after_the_speed_went_wrong():
    ident, cycles = _identified("speed_rpm")
    (f,) = [f for f in ident.findings if f.signal == "shaft_speed"][:1]
    late = [c for c in cycles if c.kind.endswith("loading") and c.start > f.start + 100]
    assert len(late) >= 5 and all(c.distance is None and "shaft_speed" in c.suspect
                                  for c in late)


# -- profile, faults, command line ----------------------------------------------------

def test_health_table_in_the_profile():
    text = dump_profile(msgspec.structs.replace(
        PROFILE, health=HealthParams(fuel_work=4.0, gear_speed=(3.0, 6.0))))
    assert "[health]" in text
    import tomllib
    p = parse_profile(tomllib.loads(text))
    assert p.health.fuel_work == 4.0 and p.health.gear_speed == (3.0, 6.0)
    with pytest.raises(ProfileError, match=r"\[health\].*fuel_wrok"):
        parse_profile({**tomllib.loads(text), "health": {"fuel_wrok": 1.0}})
    with pytest.raises(ProfileError, match=r"health.window must be a positive"):
        parse_profile({**tomllib.loads(text), "health": {"window": 0}})


def test_parse_fault():
    assert parse_fault("lift_stuck@120", 600) == ("lift_stuck", 120.0)
    assert parse_fault("lift_stuck", 600) == ("lift_stuck", 200.0)
    for bad in ("nope", "lift_stuck@x", "lift_stuck@900"):
        with pytest.raises(ValueError, match="--fault"):
            parse_fault(bad, 600)


def test_identify_health_file_and_simulate_fault(tmp_path, capsys):
    from agent.cli.main import main
    assert main(["simulate", "--out", str(tmp_path), "--duration", "900", "--rate", "10",
                 "--seed", "3", "--fault", "pressure_zero@200"]) == 0
    truth = [json.loads(x) for x in (tmp_path / "log.truth.jsonl").read_text().splitlines()]
    assert {"kind": "fault", "fault": "pressure_zero", "start": 200.0, "end": None,
            "expect": [["ls_pressure", "flat"]]} in truth
    capsys.readouterr()
    out = tmp_path / "health.jsonl"
    assert main(["identify", str(tmp_path / "log.csv"), "--machine",
                 str(tmp_path / "log.profile.toml"), "--health", str(out)]) == 0
    cyc = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert all("suspect" in c for c in cyc)
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert [(r["signal"], r["fault"]) for r in rows] == [("ls_pressure", "flat")]
    assert set(rows[0]) == {"signal", "fault", "start", "end", "detail"}
    assert rows[0]["start"] >= 200.0


def test_every_fault_is_known_to_a_rule():
    from agent.health import FAULTS as WORDS
    from agent.health import JUDGED
    for _fn, expect in FAULTS.values():
        for signal, fault in expect:
            assert fault in WORDS and (signal in JUDGED or signal == "direction")


def test_evaluate_faults_table(tmp_path, capsys):
    from agent.cli.main import main
    assert main(["simulate", "--out", str(tmp_path / "a"), "--duration", "900", "--rate",
                 "10", "--seed", "5"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(tmp_path / "a"), "--faults", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert set(got["faults"]) == set(FAULTS) and got["healthy_logs"] == 1
    assert got["false_healthy"] == 0
    assert all(v["runs"] == 1 for v in got["faults"].values())
    assert got["faults"]["pressure_zero"]["flagged"] == 1
    z = got["faults"]["pressure_zero"]
    assert z["loads"] and z["loads_null"] >= z["loads"] // 2


def test_calibrate_says_a_bucket_rests_on_a_flagged_signal():
    from agent.calibrate import Bucket, pair
    from agent.identifier import Cycle
    c = Cycle(kind="short_loading", start=10.0, end=40.0, events="flbfub", distance=None,
              load=None, fuel=0.1, duration=30.0, suspect=["ls_pressure"])
    with pytest.raises(UsageError, match="sensor-health finding"):
        pair([Bucket(line=2, start=12.0, end=38.0, load=3.0)], [c])


def test_findings_stay_bounded(monkeypatch):
    import agent.health.rules as health
    monkeypatch.setattr(health, "MAX_FINDINGS", 4)
    cols = working(4000.0)
    for k in range(10):                       # a spike every 400 s: each opens and closes
        cols["lift_angle"][1000 + 4000 * k] += 80
    fs = findings(cols, spikes=2)
    assert len(fs) == 4 and all(f.fault == "spike" for f in fs)
    assert fs[-1].start > 3000
