"""Issue 11's targets on the disturbance families (``evaluate --set families``), measured as
`loader-agent evaluate` measures them, pooled over two seeds never used while tuning
(tuning used 100, 5000 and 9000): detection >= 98%, cleaning recall >= 95%, loading with
a roll-back >= 95%, false cycles <= 1%, the median error of r on short loading cycles
<= 1.5 m; and each flag of the simulator recalled, so a family that regresses is named."""

from __future__ import annotations

import argparse

import pytest

from agent.cli import evaluate as ev
from agent.simulate.generate import FAMILY_SCENARIOS
from agent.simulate.scenario import FLAGS

SEEDS = (2026, 31337)


@pytest.fixture(scope="module")
def total():
    tot = ev.Score("all")
    patterns = ev.load_patterns(None)
    for seed in SEEDS:
        args = argparse.Namespace(dirs=[], seed=seed, duration=1800.0, rate=0.0, name="log",
                                  patterns=None, scenario_set="families")
        for name, samples, profile, truth in ev._cases(args):
            tot.merge(ev.score(name, ev.identify(samples, profile, patterns), truth,
                               profile.max_load))
    return tot


def test_every_family_scenario_is_simulated(total):
    assert len(FAMILY_SCENARIOS) == 11
    assert total.n_true() > 1000
    assert set(total.flag_true) == set(FLAGS)          # every flag drawn somewhere


def test_detection_and_false_cycles(total):
    assert total.detection() >= 0.98
    assert total.false_rate() <= 0.01
    assert total.invented == 0


def test_cleaning_recall(total):
    assert total.true["cleaning"] > 250
    assert total.detection(("cleaning",)) >= 0.95
    assert total.flag_true["stepwise_dump"] > 150
    assert total.flag_recall("stepwise_dump") >= 0.95


def test_loading_with_a_roll_back_combined_with_one_more_disturbance(total):
    assert total.flag_true["rollback"] > 250
    assert total.flag_recall("rollback") >= 0.95
    for f in ("hauler_stop", "pile_toggle", "fill_shake", "bu", "late_lift", "early_tip"):
        assert total.flag_true[f] > 30, f
        assert total.flag_recall(f) >= 0.93, f


def test_first_cycles_of_logs_that_start_within_seconds(total):
    assert total.flag_true["quick_start"] == 2 * len(FAMILY_SCENARIOS)
    assert total.flag_recall("quick_start") >= 0.9


def test_r_on_short_loading_cycles_and_the_split(total):
    assert total.r_median_error("short_loading") <= 1.5
    assert total.split_accuracy() >= 0.99


def test_simulate_writes_the_flags_and_evaluate_reports_them(tmp_path):
    """Through the command line: `simulate --flag` marks the cycles in the truth file, and
    `evaluate DIR --json` gives the recall per flag."""
    import json
    import subprocess
    import sys

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "agent.cli.main", *args],
                              capture_output=True, text=True, timeout=300, check=True).stdout

    cli("simulate", "--out", str(tmp_path), "--mission", "cleanup", "--duration", "900",
        "--seed", "12", "--flag", "stepwise_dump", "--flag", "quick_start",
        "--flag-prob", "0.9")
    truth = [json.loads(x) for x in (tmp_path / "log.truth.jsonl").read_text().splitlines()]
    stepwise = [r for r in truth if "stepwise_dump" in r.get("flags", ())]
    assert stepwise and all(r["kind"] == "cleaning" for r in stepwise)
    assert "quick_start" in truth[0].get("flags", ())
    table = cli("evaluate", str(tmp_path))
    from agent.evaluate import TABLE_LEGEND
    assert TABLE_LEGEND in table and "identified (true cycles)" in table and "load%: RMS" in table
    out = json.loads(cli("evaluate", str(tmp_path), "--json"))
    assert out["flags"]["stepwise_dump"]["true"] == len(stepwise)
    assert out["flags"]["quick_start"]["true"] == 1
    assert 0.0 <= out["flags"]["stepwise_dump"]["recall"] <= 1.0
    assert out["r_median_error_short_m"] <= 1.5


def test_the_method_as_published_misses_these_families():
    """The same scenarios (one seed) with figures 6-8 and the extensions off (`evaluate
    --baseline paper`): the roll-backs and the stepwise dumps are lost, and r measured
    from the l's stamp is metres off on short cycles."""
    import msgspec

    from agent.evaluate import PAPER_SETTINGS
    tot, r_stamp = ev.Score("all"), ev.Score("all")
    paper = ev.load_patterns("paper")
    args = argparse.Namespace(dirs=[], seed=SEEDS[0], duration=1800.0, rate=0.0, name="log",
                              patterns=None, scenario_set="families")
    for name, samples, profile, truth in ev._cases(args):
        base = msgspec.structs.replace(profile, identifier=msgspec.structs.replace(
            profile.identifier, **PAPER_SETTINGS))
        tot.merge(ev.score(name, ev.identify(samples, base, paper), truth, profile.max_load))
        stamp = msgspec.structs.replace(profile, identifier=msgspec.structs.replace(
            profile.identifier, r_from_pile=False))
        r_stamp.merge(ev.score(name, ev.identify(samples, stamp), truth, profile.max_load))
    assert tot.flag_recall("rollback") < 0.5
    assert tot.flag_recall("stepwise_dump") < 0.7
    assert tot.detection() < 0.8
    assert r_stamp.r_median_error("short_loading") > 3.0
