"""Machine profile: load model from a or b or from the calibration map; overrides."""

from __future__ import annotations

import pytest

from shared.errors import ProfileError
from shared.profile import IdentifierParams, fit_affine, load_profile, parse_profile
from tests.conftest import profile_dict


def test_fit_affine_is_least_squares():
    a, b = fit_affine([(60.0, 0.0), (120.0, 2.0), (180.0, 4.0)])
    assert a == pytest.approx(1 / 30) and b == pytest.approx(-2.0)
    a, b = fit_affine([(0.0, 0.0), (1.0, 1.0), (2.0, 1.0)])
    assert a == pytest.approx(0.5) and b == pytest.approx(1 / 6)


def test_calibration_used_when_a_b_absent(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text('[machine]\nid = "L120H-0042"\nmodel = "L120H"\nmax_load = 6.0\n'
                 "metres_per_shaft_rad = 0.05\n\n[load_model]\n"
                 "calibration = [[60.0, 0.0], [120.0, 2.0], [180.0, 4.0]]\n"
                 "\n[identifier]\ndormant_time = 8.0\n")
    prof = load_profile(p)
    assert prof.load_model.load(150.0) == pytest.approx(3.0)
    assert prof.identifier.dormant_time == 8.0
    assert prof.identifier.load_window == IdentifierParams().load_window


@pytest.mark.parametrize("ident,needle", [
    ({"dormant_time": "long"}, "Expected `float`, got `str`"),
    ({"no_such_knob": 1}, "unknown field `no_such_knob`"),
    ({"load_window": -1.0}, "load_window must be a positive number"),
    ({"lift_rate_gamma": 1.5}, "lift_rate_gamma must lie in (0, 1)"),
])
def test_bad_identifier_settings(ident, needle):
    with pytest.raises(ProfileError, match=None) as ei:
        parse_profile(profile_dict(**ident), "m.toml")
    assert needle in str(ei.value) and "m.toml" in str(ei.value)


def test_the_papers_symbols_name_the_parameters_too():
    """SPEC names the tunables by the paper's symbols: epsilon (rule 1), xi (rule 5),
    alpha, beta, L (rule 6), gamma, delta (equations 9-10), psi (section 4.3.1)."""
    given = {"epsilon": 7.0, "xi": -25.0, "alpha": 3.0, "beta": 9.0, "L": 2.0,
             "gamma": 0.7, "delta": 0.4, "psi": 25.0}
    p = parse_profile(profile_dict(**given), "m.toml").identifier
    assert (p.dormant_time, p.unload_tilt, p.load_lift, p.load_tilt, p.load_window,
            p.lift_rate_gamma, p.pressure_delta, p.long_distance) == tuple(given.values())
    with pytest.raises(ProfileError, match="gives both psi and long_distance"):
        parse_profile(profile_dict(psi=25.0, long_distance=30.0), "m.toml")
    with pytest.raises(ProfileError, match="gamma must lie in"):
        parse_profile(profile_dict(gamma=1.5), "m.toml")


def test_missing_keys_and_bad_toml(tmp_path):
    d = profile_dict()
    del d["machine"]["max_load"]
    with pytest.raises(ProfileError, match="max_load"):
        parse_profile(d)
    p = tmp_path / "x.toml"
    p.write_text("[machine\n")
    with pytest.raises(ProfileError, match="not valid TOML"):
        load_profile(p)
    d = profile_dict()
    d["load_model"] = {"a": 0.03}
    with pytest.raises(ProfileError, match="both a and b"):
        parse_profile(d)


def test_the_temperature_term_corrects_the_pressure_to_temp_ref():
    import math

    from shared.profile import LoadModel, dump_profile
    m = LoadModel(a=0.04, b=-2.0, temp_coeff=-0.15, temp_ref=40.0)
    # 20 C oil: the sensor read 0.15 x 20 = 3 bar of friction more than at 40 C
    assert m.corrected(150.0, 20.0) == pytest.approx(147.0)
    assert m.load(150.0, 20.0) == pytest.approx(0.04 * 147.0 - 2.0)
    assert m.load(150.0, 60.0) == pytest.approx(0.04 * 153.0 - 2.0)
    assert m.load(150.0, 40.0) == m.load(150.0) == pytest.approx(4.0)
    for unknown in (None, math.nan):                   # no temperature: as at temp_ref
        assert m.load(150.0, unknown) == pytest.approx(4.0)
    plain = LoadModel(a=0.04, b=-2.0)                  # no term: the oil changes nothing
    assert plain.load(150.0, 20.0) == plain.load(150.0) == pytest.approx(4.0)
    d = profile_dict()
    d["load_model"].update(temp_coeff=-0.15, temp_ref=40.0)
    p = parse_profile(d)
    assert (p.load_model.temp_coeff, p.load_model.temp_ref) == (-0.15, 40.0)
    import tomllib
    again = parse_profile(tomllib.loads(dump_profile(p)))
    assert again.load_model == p.load_model
    assert "temp_coeff" not in dump_profile(parse_profile(profile_dict()))


def test_the_correction_is_held_above_temp_max():
    """Warmer oil than temp_max is corrected as at temp_max; up to it, and colder than
    any bucket, along the line; a profile without temp_max (calibrated before) is not
    bounded; temp_max reads back from what dump_profile writes."""
    import tomllib

    from shared.profile import LoadModel, dump_profile
    m = LoadModel(a=0.04, b=-2.0, temp_coeff=-0.15, temp_ref=40.0, temp_max=52.0)
    assert m.corrected(150.0, 52.0) == pytest.approx(151.8)        # 0.15 x 12 bar
    for warmer in (52.5, 60.0, 90.0):
        assert m.corrected(150.0, warmer) == pytest.approx(151.8)
    assert m.corrected(150.0, 50.0) == pytest.approx(151.5)
    assert m.corrected(150.0, 5.0) == pytest.approx(144.75)        # colder: the line
    assert m.load(150.0, 60.0) == pytest.approx(0.04 * 151.8 - 2.0)
    assert m.load(150.0, None) == pytest.approx(4.0)
    unbounded = LoadModel(a=0.04, b=-2.0, temp_coeff=-0.15, temp_ref=40.0)
    assert unbounded.corrected(150.0, 60.0) == pytest.approx(153.0)
    d = profile_dict()
    d["load_model"].update(temp_coeff=-0.15, temp_ref=40.0, temp_max=52.0)
    p = parse_profile(d)
    assert p.load_model.temp_max == 52.0
    text = dump_profile(p)
    assert "temp_max = 52.0" in text and parse_profile(tomllib.loads(text)) == p
    d["load_model"].pop("temp_max")
    assert "temp_max" not in dump_profile(parse_profile(d))


@pytest.mark.parametrize("keys, needle", [
    ({"temp_coeff": -0.1}, "both temp_coeff and temp_ref"),
    ({"temp_ref": 40.0}, "both temp_coeff and temp_ref"),
    ({"temp_coeff": float("nan"), "temp_ref": 40.0}, "temp_coeff must be a finite"),
    ({"temp_coeff": -0.1, "temp_ref": 313.0}, r"temp_ref must lie in -50 to 150 degC"),
    ({"temp_coeff": "x", "temp_ref": 40.0}, "temp_coeff"),
    ({"temp_max": 55.0}, "temp_max bounds a temperature term"),
    ({"temp_coeff": -0.1, "temp_ref": 40.0, "temp_max": 35.0},
     r"temp_max \(35 degC\) is below temp_ref \(40 degC\)"),
    ({"temp_coeff": -0.1, "temp_ref": 40.0, "temp_max": 200.0},
     r"temp_max must lie in -50 to 150 degC"),
])
def test_a_bad_temperature_term_is_refused(keys, needle):
    d = profile_dict()
    d["load_model"].update(keys)
    with pytest.raises(ProfileError, match=needle):
        parse_profile(d, "m.toml")
