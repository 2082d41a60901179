"""The paper's failure cases (section 5.1), each on simulated data: the default
identifier handles them; the method as published (figures 6-8 with the detector
extensions off, ``evaluate --baseline paper``) does not."""

from __future__ import annotations

import dataclasses

import msgspec
import pytest

from agent.cycles.patterns import load_patterns
from agent.evaluate import PAPER_SETTINGS, Score, score
from agent.identifier import identify
from agent.simulate.generate import Scenario, simulate
from tests.conftest import profile_of, samples_of

DUR = 1500.0


def evaluate(sc: Scenario, patterns=None, seeds=(1, 2), **ident) -> Score:
    total = Score(sc.name)
    for seed in seeds:
        sim = simulate(dataclasses.replace(sc, seed=seed, duration=DUR))
        prof = profile_of(sim)
        if ident:
            prof = msgspec.structs.replace(
                prof, identifier=msgspec.structs.replace(prof.identifier, **ident))
        cycles = identify(samples_of(sim), prof, patterns)
        total.merge(score(sc.name, cycles, sim.truth, prof.max_load))
    return total


PAPER = load_patterns("paper")


def paper(sc: Scenario) -> Score:
    return evaluate(sc, PAPER, **PAPER_SETTINGS)


def test_short_stop_inside_long_loading():
    sc = Scenario("stops", "intermediate", "gravel", "long", stop_prob=1.0)
    ours, pap = evaluate(sc), paper(sc)
    kinds = ("long_loading",)
    assert ours.detection(kinds) >= 0.95
    assert pap.detection(kinds) < ours.detection(kinds) - 0.2   # the stop breaks the cycle
    assert ours.invented == 0


def test_bucket_shaking_with_shot_rock():
    sc = Scenario("rock", "beginner", "shot_rock", "short")
    ours, pap = evaluate(sc), paper(sc)
    kinds = ("short_loading",)
    assert ours.detection(kinds) >= 0.95
    assert pap.detection(kinds) < ours.detection(kinds) - 0.1


def test_rolling_back_on_a_slope_with_forward_selected():
    sc = Scenario("slope", "intermediate", "gravel", "short", slope_roll=0.8)
    ours, pap = evaluate(sc), paper(sc)
    assert ours.detection(("short_loading",)) >= 0.95
    # the roll-back is counted with its true sign, so r stays short
    assert ours.split_accuracy() >= 0.99
    assert pap.detection(("short_loading",)) < 0.6
    # without reversal candidates these cycles are lost too
    assert evaluate(sc, reversal_dip_speed=0.0).detection(("short_loading",)) < 0.6


def test_order_swaps_and_toggles_at_the_receiver():
    """The beginner swaps ub/bu half of the time and toggles f/b in 30% of cycles."""
    sc = Scenario("toggles", "beginner", "gravel", "short")
    ours = evaluate(sc)
    assert ours.detection(("short_loading",)) >= 0.97
    assert ours.false_rate() <= 0.02


def test_approximate_matching_repairs_missing_loading_events():
    """With the relaxed loading detector off and a strict beta (20 deg), shaken buckets
    lose their l; one edit restores the cycle, and nothing is invented."""
    sc = Scenario("rock", "beginner", "shot_rock", "short")
    exact = [dataclasses.replace(p, max_edits=0) for p in load_patterns()]
    strict = {"weak_load_window": 0.0, "load_tilt": 20.0}
    with_edits = evaluate(sc, None, **strict)
    without = evaluate(sc, exact, **strict)
    kinds = ("short_loading",)
    assert without.detection(kinds) < 0.90
    assert with_edits.detection(kinds) >= without.detection(kinds) + 0.08
    assert with_edits.detection(kinds) >= 0.9
    assert with_edits.invented == 0 and with_edits.false < without.false


@pytest.mark.parametrize("rate", [10.0, 25.0, 50.0])
def test_sample_rate_does_not_matter(rate):
    sc = Scenario("rate", "intermediate", "shot_rock", "mixed", rate_hz=rate)
    s = evaluate(sc, seeds=(3,))
    assert s.detection() >= 0.95 and s.false_rate() <= 0.03
