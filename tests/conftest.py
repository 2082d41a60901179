"""Shared fixtures: hand-built signals and small simulated logs."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from agent.simulate.generate import Scenario, SimulatedLog, simulate
from shared.profile import MachineProfile, parse_profile
from shared.signals import COLUMNS, OperatorColumn, Samples


def profile_dict(**ident) -> dict:
    return {"machine": {"id": "M1", "model": "L120H", "max_load": 6.0,
                        "metres_per_shaft_rad": 0.05},
            "load_model": {"a": 0.031, "b": -1.9}, "identifier": ident}


@pytest.fixture
def profile() -> MachineProfile:
    return parse_profile(profile_dict())


def samples_of(sim: SimulatedLog) -> Samples:
    c = sim.columns
    return Samples(**{f: c[f].astype(float) for f in COLUMNS},
                   operator=OperatorColumn.of(c["operator"]))


def profile_of(sim: SimulatedLog) -> MachineProfile:
    return parse_profile(tomllib.loads(sim.machine.profile_toml()), sim.scenario.name)


@pytest.fixture(scope="session")
def short_sim() -> SimulatedLog:
    return simulate(Scenario("short", "intermediate", "gravel", "short", duration=600, seed=11))


def build(t: np.ndarray, **cols) -> Samples:
    """A hand-built chunk: unspecified columns are zeros (direction +1)."""
    n = t.shape[0]
    base = {"shaft_speed": np.zeros(n), "direction": np.ones(n), "gear": np.ones(n),
            "lift_angle": np.zeros(n), "tilt_angle": np.zeros(n),
            "ls_pressure": np.full(n, 20.0), "fuel_rate": np.full(n, 5.0)}
    base.update({k: np.asarray(v, dtype=float) for k, v in cols.items()})
    return Samples(t=np.asarray(t, dtype=float), **base)


@pytest.fixture
def procs(tmp_path):
    """Child processes of a test (tests/fleet.py), killed by PID when it ends."""
    from tests.fleet import Procs
    p = Procs(tmp_path)
    yield p
    p.cleanup()


@pytest.fixture
def tenant_db(tmp_path):
    """A fleet database with one machine of customer acme and three of its cycles."""
    import time

    from collector.store.db import Store
    from shared import wire
    from tests.test_rules import cycle
    st = Store(tmp_path / "t.duckdb")
    st.upsert_machine(wire.Hello(wire.SCHEMA_VERSION, "acme", "m1", "L", 6.0, "t"), 0.0)
    st.insert_cycles([("acme", "m1", cycle(i)) for i in range(3)], time.time())
    yield st
    st.close()
