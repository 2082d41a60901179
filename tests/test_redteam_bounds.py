"""Red team, third round (issue 29): validation at every boundary. Implausible machine
numbers, calibration maps, time stamps, pattern files and oversized input are refused
with one line naming the file and the key or line; no input gives a traceback."""

from __future__ import annotations

import pytest

from collector.store.db import Store
from shared import wire
from shared.errors import ProfileError
from shared.profile import parse_profile
from tests.conftest import profile_dict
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
