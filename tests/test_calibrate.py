"""Field calibration (loader-agent calibrate) and what the sensor reads during a lift
([load_model] pump_margin), on both hydraulic families of the simulator."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path
from types import SimpleNamespace as C

import msgspec
import numpy as np
import pytest

from agent.calibrate import Bucket, fit, pair, read_known
from agent.identifier import identify
from agent.simulate.generate import Scenario, simulate, write_log
from agent.source.logfile import read_log
from shared.errors import ProfileError, UsageError
from shared.profile import dump_profile, load_profile, parse_profile
from tests.conftest import profile_dict

MACHINE = 77     # one machine for the calibration run and the logs after it


def cyc(start, end, p=100.0, kind="short_loading", load=3.0):
    return C(kind=kind, start=start, end=end, pressure=p, load=load)


def test_known_file_errors_name_the_line(tmp_path):
    f = tmp_path / "k.csv"
    f.write_text("start,end,load\n10,40,3.5\n50,x,2\n")
    with pytest.raises(UsageError, match=r"k.csv: line 3, column end: 'x' is not a number"):
        read_known(f)
    f.write_text("start,end\n1,2\n")
    with pytest.raises(UsageError, match="missing column"):
        read_known(f)
    f.write_text("start,end,load\n10,5,1\n")
    with pytest.raises(UsageError, match="line 2: end 5 is not after start 10"):
        read_known(f)
    f.write_text("start,end,load\n10,40,3.5\n")
    assert read_known(f) == [Bucket(2, 10.0, 40.0, 3.5)]


def test_each_span_pairs_with_the_one_cycle_it_covers_most():
    cycles = [cyc(10, 40), cyc(40, 70), cyc(70, 75, kind="dormant"), cyc(80, 110)]
    # spans a second or two off either way still pick their cycle
    got = pair([Bucket(2, 11.5, 41.5, 1), Bucket(3, 38.5, 69, 2), Bucket(4, 79, 112, 3)],
               cycles)
    assert got == [cycles[0], cycles[1], cycles[3]]
    with pytest.raises(UsageError, match=r"line 2 \(70-79 s\): no identified loading cycle"):
        pair([Bucket(2, 70, 79, 1)], cycles)
    with pytest.raises(UsageError, match=r"line 2 \(10-70 s\): covers two loading cycles"):
        pair([Bucket(2, 10, 70, 1)], cycles)
    with pytest.raises(UsageError, match="cover the same loading cycle"):
        pair([Bucket(2, 10, 40, 1), Bucket(3, 12, 41, 1)], cycles)
    with pytest.raises(UsageError, match="no pressure estimate"):
        pair([Bucket(2, 10, 40, 1)], [cyc(10, 40, p=None)])


def test_cover_threshold_from_both_sides():
    c = [cyc(0, 30)]
    assert pair([Bucket(2, 15, 60, 1)], c) == c             # half of the cycle: covered
    with pytest.raises(UsageError, match="no identified loading cycle"):
        pair([Bucket(2, 15.1, 60, 1)], c)                   # just under half


def _buckets(loads):
    return [Bucket(i + 2, 40 * i, 40 * i + 30, m) for i, m in enumerate(loads)]


def test_fit_recovers_the_line_and_refuses_what_it_cannot_fit():
    p = np.linspace(80, 200, 10)
    loads = 0.05 * p - 3.0
    f = fit(_buckets(loads), [cyc(0, 1, x) for x in p], max_load=8.0)
    assert (f.a, f.b) == pytest.approx((0.05, -3.0))
    assert f.rmse < 1e-9 and f.loo_rmse < 1e-9
    with pytest.raises(UsageError, match="3 weighed buckets: the load model has 2 "
                                         "parameters and needs at least 4"):
        fit(_buckets(loads[:3]), [cyc(0, 1, x) for x in p[:3]], max_load=8.0)
    # the loads must span 40% of max_load: 3.19 t of 8 t is too little, 3.2 t enough
    narrow = np.linspace(4.0, 7.19, 10)
    with pytest.raises(UsageError, match="span 3.19 t, less than 40% of max_load"):
        fit(_buckets(narrow), [cyc(0, 1, x) for x in p], max_load=8.0)
    fit(_buckets(np.linspace(4.0, 7.2, 10)), [cyc(0, 1, x) for x in p], max_load=8.0)
    # a wrong note is named
    bad = loads.copy()
    bad[6] += 1.5
    with pytest.raises(UsageError, match=r"line 8 \(240-270 s\): weighed 6.50 t but the "
                                         r"other buckets predict 5.00 t \(an outlier"):
        fit(_buckets(bad), [cyc(0, 1, x) for x in p], max_load=8.0)


def test_pump_margin_key_and_profile_round_trip(tmp_path):
    d = profile_dict()
    d["load_model"]["pump_margin"] = "pump"
    with pytest.raises(ProfileError, match="pump_margin must be one of none, standby"):
        parse_profile(d)
    d["load_model"]["pump_margin"] = "standby"
    d["load_model"]["fitted"] = {"date": "2026-12-14T10:00:00Z", "buckets": 12,
                                 "rmse_t": 0.08, "pressure_bar": [80.5, 201.0]}
    d["identifier"] = {"unload_tilt": -25.0, "load_forward_leg": False}
    p = parse_profile(d)
    assert parse_profile(tomllib.loads(dump_profile(p))) == p
    assert parse_profile(profile_dict()).load_model.pump_margin == "none"


def _sim(tmp, name, *, seed, hydraulics, oil, operator="intermediate", duration=900):
    sim = simulate(Scenario(name, operator, "gravel", "short", duration=duration, seed=seed,
                            hydraulics=hydraulics, oil_temp=oil, machine_seed=MACHINE))
    return sim, write_log(sim, tmp / name, "log")


def _errors(profile, log, truth, method=None):
    if method:
        profile = msgspec.structs.replace(profile, identifier=msgspec.structs.replace(
            profile.identifier, load_method=method))
    true = [r for r in truth if r["kind"].endswith("loading")]
    got = []
    for c in identify(read_log(log), profile):
        if c.kind.endswith("loading") and c.load is not None:
            r = min(true, key=lambda r: abs(r["start"] - c.start))
            if abs(r["start"] - c.start) < 3:
                got.append((c.load, r["load"]))
    est, ref = np.array(got).T
    assert len(got) > 0.9 * len(true)
    return (float(np.sqrt(np.mean((est - ref) ** 2))) / profile.max_load,
            float(est.sum() / ref.sum() - 1))


@pytest.fixture(scope="module")
def families(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cal")
    out = {}
    for fam in ("lineloss", "margin"):
        cal, cp = _sim(tmp, f"{fam}-cal", seed=31, hydraulics=fam, oil=15.0,
                       operator="calibration", duration=600)
        ev, ep = _sim(tmp, f"{fam}-ev", seed=32, hydraulics=fam, oil=15.0)
        out[fam] = (cal, cp, ev, ep)
    return out


@pytest.mark.parametrize("fam", ["lineloss", "margin"])
def test_uncalibrated_is_no_worse_than_the_method_as_published(families, fam):
    _, _, ev, ep = families[fam]
    prof = load_profile(ep["profile"])
    assert prof.load_model.pump_margin == ("standby" if fam == "margin" else "none")
    rmse, _ = _errors(prof, ep["log"], ev.truth)
    paper, _ = _errors(prof, ep["log"], ev.truth, "paper")
    assert rmse <= paper + 0.002, (rmse, paper)


def test_a_margin_subtracted_where_the_sensor_reads_none_reads_low(families):
    """The rule: subtract the pump's standby pressure only where the profile says the
    sensor reads a load-sensing margin. On a sensor that reads the lift pressure plus
    line losses, subtracting it (the old default) reads every bucket low."""
    _, _, ev, ep = families["lineloss"]
    prof = load_profile(ep["profile"])
    _, tonnage = _errors(prof, ep["log"], ev.truth)
    _, forced = _errors(prof, ep["log"], ev.truth, "standby")
    assert forced < -0.05 and forced < tonnage - 0.1


@pytest.mark.parametrize("fam", ["lineloss", "margin"])
def test_calibrate_on_twelve_weighed_buckets(families, fam, tmp_path):
    _, cp, ev, ep = families[fam]
    known = tmp_path / "known.csv"
    lines = Path(cp["known"]).read_text().splitlines()
    known.write_text("\n".join(lines[:13]) + "\n")               # 12 buckets
    out = tmp_path / "cal.toml"
    r = subprocess.run([sys.executable, "-m", "agent.cli.main", "calibrate", str(cp["log"]),
                        "--machine", str(cp["profile"]), "--known", str(known), "--out",
                        str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("line ") == 12 and "leave-one-out" in r.stderr
    # the run's oil stayed at 15 C: a and b only, said in one line; the table shows it
    assert ("a and b fitted without a temperature term: the buckets' oil temperature "
            "spans") in r.stderr and "oil C" in r.stderr
    new = load_profile(out)
    before = load_profile(cp["profile"])
    assert (new.id, new.model, new.max_load) == (before.id, before.model, before.max_load)
    fitted = dict(new.load_model.fitted)
    assert fitted["buckets"] == 12 and fitted["rmse_t"] < 0.03 * new.max_load
    assert new.load_model.temp_coeff is None and fitted["temp_term"] == "none"
    assert 14.0 <= fitted["oil_temp_c"][0] <= fitted["oil_temp_c"][1] <= 16.0
    assert new.load_model.pump_margin == before.load_model.pump_margin
    # a later log of the same machine (other seed, same oil temperature)
    rmse, tonnage = _errors(new, ep["log"], ev.truth)
    assert rmse <= 0.03 and abs(tonnage) <= 0.015, (rmse, tonnage)


def test_calibrate_errors_are_one_line(families, tmp_path):
    _, cp, _, _ = families["margin"]
    known = tmp_path / "known.csv"
    known.write_text("start,end,load\n1,3,2.0\n")
    r = subprocess.run([sys.executable, "-m", "agent.cli.main", "calibrate", str(cp["log"]),
                        "--machine", str(cp["profile"]), "--known", str(known), "--out",
                        str(tmp_path / "x.toml")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "error: line 2 (1-3 s): no identified loading cycle in this span"]
    assert not (tmp_path / "x.toml").exists()


# -- the temperature term -----------------------------------------------------------------


def _temp_cycles(p, temps):
    return [C(kind="short_loading", start=40 * i, end=40 * i + 30, pressure=x, load=None,
              oil_temp=t) for i, (x, t) in enumerate(zip(p, temps, strict=True))]


def _warm_buckets(slope=-0.15, span=(15.0, 55.0), noise=0.05, seed=3):
    """12 buckets: load = 0.05 (p - slope (T - 35)) - 3, plus scale noise (t)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(90, 190, 12)
    temps = np.round(np.linspace(*span, 12))
    loads = 0.05 * (p - slope * (temps - 35.0)) - 3.0 + rng.normal(0, noise, 12)
    return p, temps, loads


def test_fit_recovers_the_temperature_term_from_hand_built_buckets():
    from agent.calibrate import MIN_TEMP_SPAN
    p, temps, loads = _warm_buckets(noise=0.0)
    f = fit(_buckets(loads), _temp_cycles(p, temps), max_load=8.0)
    assert f.temp_coeff == pytest.approx(-0.15) and f.temp_ref == pytest.approx(35.0)
    assert (f.a, f.b) == pytest.approx((0.05, -3.0)) and f.loo_rmse < 1e-9
    assert f.loo_ab is not None and f.loo_ab > 0.05
    assert f.note.startswith("oil temperature 15-55 C: temperature term fitted, -0.150 "
                             "bar/degC at 35 C, held above 55 C")
    assert f.temp_max == 55.0                           # the warmest bucket's temperature
    # with scale noise the term still wins its leave-one-out comparison
    p, temps, loads = _warm_buckets()
    f = fit(_buckets(loads), _temp_cycles(p, temps), max_load=8.0)
    assert f.temp_coeff == pytest.approx(-0.15, abs=0.05) and f.loo_rmse < f.loo_ab
    # just under the minimum span: a and b only, and why
    p, temps, loads = _warm_buckets(span=(30.0, 30.0 + MIN_TEMP_SPAN - 1))
    f = fit(_buckets(loads), _temp_cycles(p, temps), max_load=8.0)
    assert f.temp_coeff is None and f.note == (
        "a and b fitted without a temperature term: the buckets' oil temperature spans "
        f"{MIN_TEMP_SPAN - 1:.0f} C (30-54 C), less than {MIN_TEMP_SPAN:.0f} C")
    p, temps, loads = _warm_buckets(span=(30.0, 30.0 + MIN_TEMP_SPAN))
    assert fit(_buckets(loads), _temp_cycles(p, temps), 8.0).temp_coeff is not None


def test_the_temperature_term_needs_five_buckets():
    """Three parameters need PARAMS + 3 = 5 buckets (a leave-one-out fit of 3 parameters
    on 3 buckets fits anything): on 4 spanning 30 C, a and b alone, and why; on 5, the
    term."""
    p, temps, loads = _warm_buckets(noise=0.0)
    pick = np.array([0, 11, 3, 8, 5])                  # 15-55 C among the first four
    assert np.ptp(temps[pick[:4]]) >= 25.0
    f = fit(_buckets(loads[pick[:4]]), _temp_cycles(p[pick[:4]], temps[pick[:4]]), 8.0)
    assert f.temp_coeff is None and f.note.endswith("4 buckets are too few for a third "
                                                    "parameter"), f.note
    f = fit(_buckets(loads[pick]), _temp_cycles(p[pick], temps[pick]), 8.0)
    assert f.temp_coeff == pytest.approx(-0.15)


def test_heavy_buckets_weighed_cold_are_warned_of():
    """Loads and oil temperatures that go together confound the term's slope with the
    load's: warned of beyond a correlation of 0.6 either way, not below."""
    from agent.calibrate import CONFOUNDED
    p, temps, loads = _warm_buckets(noise=0.0)
    order = np.argsort(p)
    for sign, word in ((-1, "colder"), (1, "warmer")):
        t_sorted = temps[::sign]                # the heaviest bucket the coldest (-1)
        q, t = p[order], t_sorted
        m = 0.05 * (q - (-0.15) * (t - 35.0)) - 3.0
        f = fit(_buckets(m), _temp_cycles(q, t), max_load=8.0)
        r = np.corrcoef(m, t)[0, 1]
        assert abs(r) > CONFOUNDED and f.temp_coeff is not None
        assert f.warning.startswith(f"warning: the heavier buckets were weighed in {word} "
                                    f"oil than the lighter ones (correlation of load and "
                                    f"oil temperature {r:+.2f})"), f.warning
    f = fit(_buckets(loads), _temp_cycles(p, temps), max_load=8.0)   # loads at random
    assert abs(np.corrcoef(loads, temps)[0, 1]) < CONFOUNDED and f.warning == ""
    # just either side of the threshold, on the same buckets
    import agent.calibrate as cal
    q, t = p[order], temps[::-1]
    m = 0.05 * (q + 0.15 * (t - 35.0)) - 3.0
    r = abs(np.corrcoef(m, t)[0, 1])
    for limit, warned in ((r - 1e-6, True), (r + 1e-6, False)):
        old = cal.CONFOUNDED
        cal.CONFOUNDED = limit
        try:
            assert bool(fit(_buckets(m), _temp_cycles(q, t), 8.0).warning) is warned
        finally:
            cal.CONFOUNDED = old


def test_a_term_that_does_not_lower_the_leave_one_out_rmse_is_not_kept():
    p, temps, loads = _warm_buckets(slope=0.0, noise=0.08, seed=5)
    f = fit(_buckets(loads), _temp_cycles(p, temps), max_load=8.0)
    assert f.temp_coeff is None
    assert "the temperature term does not lower the leave-one-out RMSE" in f.note
    assert f.loo_rmse == pytest.approx(f.loo_ab)


def test_without_temperatures_an_existing_term_is_kept_and_applied():
    p, temps, loads = _warm_buckets(noise=0.0)
    f = fit(_buckets(loads), _temp_cycles(p, [None] * 12), max_load=8.0)
    assert f.temp_coeff is None and f.note.endswith("the log has no oil temperature")
    gap = list(temps)
    gap[3] = None
    assert "1 bucket(s) without an oil temperature" in fit(
        _buckets(loads), _temp_cycles(p, gap), 8.0).note
    # buckets at 20-30 C, the profile's term known: fitted through the corrected pressures
    p, temps, loads = _warm_buckets(span=(20.0, 30.0), noise=0.0)
    f = fit(_buckets(loads), _temp_cycles(p, temps), 8.0, keep=(-0.15, 35.0))
    assert (f.temp_coeff, f.temp_ref) == (-0.15, 35.0)
    assert (f.a, f.b) == pytest.approx((0.05, -3.0)) and f.rmse < 1e-9
    assert f.note.endswith("kept the profile's temp_coeff -0.150 bar/degC at 35 C")
    assert f.temp_max is None                           # the profile had none
    # the kept term held above the profile's temp_max: buckets at 20-30 C corrected as
    # at 25 C at most, so the fit through them reads the slope that that leaves
    f = fit(_buckets(loads), _temp_cycles(p, temps), 8.0, keep=(-0.15, 35.0), keep_max=25.0)
    assert f.temp_max == 25.0
    held = p - (-0.15) * (np.minimum(temps, 25.0) - 35.0)
    a, b = np.polyfit(held, loads, 1)
    assert (f.a, f.b) == pytest.approx((a, b)) and f.rmse > 1e-3


def test_the_cycle_oil_temperature_and_its_stream():
    from agent.estimates.temperature import STALE, OilTemperature, cycle_oil_temp
    t = np.arange(0.0, 100.0, 1.0)
    temp = 20.0 + 0.1 * t
    temp[50:60] = np.nan                                   # a gap
    assert cycle_oil_temp(t, temp, 10.0, 20.0) == pytest.approx(21.5)   # the median
    spiked = temp.copy()
    spiked[12] = 90.0                                      # one bad reading moves it a step
    assert cycle_oil_temp(t, spiked, 10.0, 20.0) == pytest.approx(21.6)
    assert cycle_oil_temp(t, temp, 52.0, 58.0) == pytest.approx(24.9)   # the last before
    assert cycle_oil_temp(t, temp, 150.0, 160.0) is None              # none in STALE
    assert cycle_oil_temp(t, temp, 150.0, 99.0 + STALE) == pytest.approx(29.9)
    assert cycle_oil_temp(t, np.full(100, np.nan), 10.0, 20.0) is None
    whole = OilTemperature(300.0)
    whole.update(t, temp)
    parts = OilTemperature(300.0)
    for k in range(0, 100, 7):
        parts.update(t[k:k + 7], temp[k:k + 7])
    for w in ((10.0, 20.0), (52.0, 58.0), (0.0, 99.0)):
        assert whole.at(*w) == parts.at(*w) == cycle_oil_temp(t, temp, *w)
    assert OilTemperature(300.0).at(10.0, 20.0) is None      # no column: not known
    # stamps that go back are dropped against every earlier one, not only the previous
    back = OilTemperature(300.0)
    back.update(np.array([1.0, 3.0, 2.0, 2.5]), np.array([20.0, 21.0, 90.0, 90.0]))
    back.update(np.array([2.8, 4.0]), np.array([90.0, 22.0]))
    kept_t, kept_temp = back._hist.columns(0.0, 10.0, ("t", "temp"))
    assert list(kept_t) == [1.0, 3.0, 4.0] and list(kept_temp) == [20.0, 21.0, 22.0]
    short = OilTemperature(240.0)                              # memory: the history only
    t2 = np.arange(0.0, 2000.0, 0.02)
    for k in range(0, t2.shape[0], 5000):
        short.update(t2[k:k + 5000], np.full(5000, 30.0))
    assert len(short._hist) < (240.0 + 2 * 100.0) / 0.02


def test_the_identifier_corrects_each_cycle_by_its_oil_temperature():
    import dataclasses

    from agent.identifier import identify
    from shared.profile import LoadModel
    from tests.conftest import profile_of
    sim = simulate(Scenario("oil", "intermediate", "gravel", "short", duration=400, seed=8,
                            oil_temp=20.0))
    prof = profile_of(sim)
    s = sim.samples()
    assert s.oil_temp is not None and np.median(s.oil_temp) == 20.0
    plain = identify(s, prof)
    lm = prof.load_model
    term = msgspec.structs.replace(prof, load_model=LoadModel(
        a=lm.a, b=lm.b, pump_margin=lm.pump_margin, temp_coeff=-0.2, temp_ref=40.0))
    warm = identify(s, term)
    loads = [(c, d) for c, d in zip(plain, warm, strict=True) if c.load is not None]
    assert len(loads) >= 5
    for c, d in loads:
        assert c.oil_temp is not None and 19.0 <= c.oil_temp <= 21.0
        # 20 C below temp_ref: the sensor read 0.2 x (40 - oil) bar of friction more
        want = lm.a * (c.pressure - 0.2 * (40.0 - c.oil_temp)) + lm.b
        assert d.load == pytest.approx(max(want, 0.0), abs=0.002)
        assert d.pressure == c.pressure
    # a log without the column: the cycles of the profile without the term
    bare = dataclasses.replace(s, oil_temp=None)
    assert [(c.start, c.load) for c in identify(bare, term)] == [
        (c.start, c.load) for c in plain]
    assert all(c.oil_temp is None for c in identify(bare, term))


def test_the_simulators_two_friction_laws():
    """Both laws: 14 bar at 5 C, 5 bar at 85 C, falling as the oil warms; the exponential
    one flattens (each degree takes less the warmer), the linear one takes the same each
    degree; the choice changes the lift pressures only, by their difference."""
    from agent.simulate.machine import (
        FRICTION_FLOOR,
        FRICTION_LAWS,
        lift_friction,
        lift_frictions,
    )
    assert FRICTION_LAWS == ("exponential", "linear")
    temps = np.arange(5.0, 86.0, 5.0)
    for law in FRICTION_LAWS:
        f = lift_frictions(temps, law)
        assert f[0] == pytest.approx(14.0) and f[-1] == pytest.approx(5.0, abs=0.35)
        assert np.all(np.diff(f) < 0)
        assert lift_friction(40.0, law) == pytest.approx(float(lift_frictions(40.0, law)))
    assert np.all(np.diff(lift_frictions(temps), 2) > 0)                  # flattening
    assert np.diff(lift_frictions(temps, "linear")) == pytest.approx(np.full(16, -0.5625))
    assert lift_friction(120.0, "linear") == FRICTION_FLOOR
    with pytest.raises(ValueError, match="friction law must be one of"):
        lift_frictions(40.0, "cubic")
    runs = {law: simulate(Scenario("f", "intermediate", "gravel", "short", duration=200,
                                   seed=9, oil_temp=40.0, friction=law))
            for law in FRICTION_LAWS}
    a, b = (runs[law].columns for law in FRICTION_LAWS)
    for col in ("t", "lift_angle", "tilt_angle", "shaft_speed", "oil_temp"):
        assert np.array_equal(a[col], b[col], equal_nan=True), col
    extra = lift_friction(40.0, "linear") - lift_friction(40.0)       # 2.95 bar
    diff = b["lift_pressure"] - a["lift_pressure"]                    # 0.1 bar rounding
    rising = np.abs(diff - extra) < 0.11
    assert np.all((diff > -0.11) & (diff < extra + 0.11))   # (between: a rise's edge)
    assert rising.sum() > 50 and rising.sum() > 10 * ((diff > 0.11) & ~rising).sum()


def _cli_calibrate(log, profile, known, out):
    r = subprocess.run([sys.executable, "-m", "agent.cli.main", "calibrate", str(log),
                        "--machine", str(profile), "--known", str(known), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return load_profile(out), r.stderr


def test_calibrate_writes_the_warmest_bucket_as_temp_max_and_a_later_one_keeps_it(tmp_path):
    """A warm-up calibration (12 buckets, 15 C warming toward 55 C, the linear friction
    law) writes temp_max, the warmest bucket's oil temperature, beside the term; a later
    calibration at one temperature keeps the term and its temp_max."""
    warm = simulate(Scenario("w", "calibration", "gravel", "short", duration=2400, seed=31,
                             oil_temp=15.0, warm_to=55.0, friction="linear",
                             machine_seed=MACHINE))
    wp = write_log(warm, tmp_path / "warm", "log")
    rows = Path(wp["known"]).read_text().splitlines()
    pick = np.linspace(1, len(rows) - 1, 12).round().astype(int)
    known = tmp_path / "known.csv"
    known.write_text("\n".join([rows[0], *(rows[i] for i in pick)]) + "\n")
    prof, err = _cli_calibrate(wp["log"], wp["profile"], known, tmp_path / "cal.toml")
    lm, fitted = prof.load_model, dict(prof.load_model.fitted)
    assert lm.temp_coeff is not None and lm.temp_coeff < 0 and fitted["temp_term"] == "fitted"
    assert lm.temp_max == fitted["oil_temp_c"][1] and 50.0 <= lm.temp_max <= 55.0
    assert f"held above {lm.temp_max:g} C" in err
    again = simulate(Scenario("c", "calibration", "gravel", "short", duration=600, seed=33,
                              oil_temp=45.0, friction="linear", machine_seed=MACHINE))
    cp = write_log(again, tmp_path / "const", "log")
    rows = Path(cp["known"]).read_text().splitlines()
    known.write_text("\n".join(rows[:13]) + "\n")
    kept, err = _cli_calibrate(cp["log"], tmp_path / "cal.toml", known, tmp_path / "k.toml")
    assert dict(kept.load_model.fitted)["temp_term"] == "kept"
    assert (kept.load_model.temp_coeff, kept.load_model.temp_ref, kept.load_model.temp_max) \
        == (lm.temp_coeff, lm.temp_ref, lm.temp_max)
