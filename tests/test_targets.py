"""The issue's targets, measured as `loader-agent evaluate` measures them, on seeds the
identifier was never tuned on (development used 100, 5000, 9000)."""

from __future__ import annotations

import argparse

import pytest

from agent.cli import evaluate as ev


def measure(seed: int):
    args = argparse.Namespace(dirs=[], seed=seed, duration=1800.0, rate=0.0, name="log",
                              patterns=None, json=False, check=False)
    scores, total, _paper = [], ev.Score("all"), ev.Score("all")
    patterns = ev.load_patterns(None)
    for name, samples, profile, truth in ev._cases(args):
        s = ev.score(name, ev.identify(samples, profile, patterns), truth, profile.max_load)
        scores.append(s)
        total.merge(s)
    return scores, total


@pytest.mark.parametrize("seed", [2026, 31337])
def test_targets_with_margin(seed):
    scores, total = measure(seed)
    assert total.n_true() > 400
    assert total.detection() >= 0.98                        # target 97%
    assert min(s.detection() for s in scores) >= 0.93       # target 90% per scenario
    assert total.false_rate() <= 0.01                       # target 2%
    assert total.invented == 0
    assert total.load_rmse() <= 0.035                       # target 5% of max_load
    assert total.split_accuracy() >= 0.995                  # target 99%
