"""Operators, materials, disturbance flags and missions of the simulator.

A mission is a sequence of activities (short or long loading, cleaning, dormant
waits, unspecified driving) performed by an operator style on a material; each
activity is scripted as actuator keyframes with ground truth (script.py, the loading
and cleaning cycles in activities.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from agent.simulate.script import Script

__all__ = ["OPERATORS", "MATERIALS", "MISSIONS", "FLAGS", "Operator", "Material",
           "build_mission", "operator"]


@dataclass(frozen=True)
class Operator:
    name: str
    speed: float        # pace factor
    fill: float         # mean fill factor
    fill_sd: float
    shake: float        # probability of shaking the bucket while filling (x material factor)
    toggle: float       # probability of an f/b repositioning toggle at the hauler
    bu: float           # probability of reversing before the dump completes (b before u)
    hesitate: float     # probability of a brief stop on the way (shorter than a dormant)
    dump_shake: float   # probability of shaking the bucket while dumping


OPERATORS = {
    "experienced": Operator("experienced", 1.10, 0.96, 0.04, 0.15, 0.05, 0.30, 0.05, 0.10),
    "intermediate": Operator("intermediate", 0.90, 0.90, 0.07, 0.30, 0.15, 0.40, 0.12, 0.20),
    "beginner": Operator("beginner", 0.70, 0.82, 0.10, 0.45, 0.30, 0.50, 0.25, 0.35),
}

#: A field calibration run: normal cycles, buckets deliberately filled from about half to
#: full so the weighed loads span the range (not one of the evaluation styles).
CALIBRATION = Operator("calibration", 0.90, 0.75, 0.20, 0.15, 0.05, 0.30, 0.05, 0.10)


def operator(name: str) -> Operator:
    """An operating style by name: one of OPERATORS, or "calibration"."""
    return CALIBRATION if name == "calibration" else OPERATORS[name]


@dataclass(frozen=True)
class Material:
    name: str
    shake: float       # multiplies the operator's shake probability
    breakout: float    # digging reaction 0-1 (pressure peaks at the pile)
    fill_factor: float


MATERIALS = {
    "gravel": Material("gravel", 0.5, 0.5, 1.0),
    "shot_rock": Material("shot_rock", 1.6, 1.0, 0.92),
}

MISSIONS = ("short", "long", "mixed", "rehandle", "medium", "cleanup")

#: Disturbances a scenario can add on top of its operator's habits, each drawn per cycle
#: with the scenario's ``flag_prob`` (from a stream of its own, so a scenario without
#: flags is simulated as before). A cycle's truth record lists those it got, so
#: ``evaluate`` reports recall per flag.
FLAGS = {
    # cleaning: the bucket emptied in several steps (tilt lowered, held, lowered again,
    # perhaps back up a little between steps) instead of one sweep
    "stepwise_dump": "cleaning",
    # the log starts with forward selected and the machine moves off within seconds
    "quick_start": "first",
    # loading on a slope: the loader rolls back out of the pile with forward or neutral
    # selected
    "rollback": "loading",
    # loading: a stop at the hauler before the dump (a few seconds to half a minute)
    "hauler_stop": "loading",
    # loading: a forward/backward toggle at the pile before backing out
    "pile_toggle": "loading",
    # loading: the bucket shaken while filling
    "fill_shake": "loading",
    # loading and cleaning: reversing before the dump completes (b before u)
    "bu": "any",
    # loading: the boom lifted to dump height only at the hauler, standing
    "late_lift": "loading",
    # loading: tipping while the boom still rises
    "early_tip": "loading",
    # loading: the bucket shaken while dumping, its tilt back across xi (never far
    # enough above it to re-arm rule 5)
    "xi_shake": "loading",
}


def build_mission(script: Script, mission: str, duration: float) -> None:
    """Fill ``script`` with a mission of about ``duration`` seconds."""
    rng = script.rng
    if mission not in MISSIONS:
        raise ValueError(f"unknown mission {mission!r}; expected one of {', '.join(MISSIONS)}")
    if rng.random() < 0.5 and "quick_start" not in script.flags:
        script.dormant(script.u(15, 40))
    if "quick_start" in script.flags and script.frng.random() < 0.5:
        script.cleaning()     # the first cycle of the log a cleaning
    while script.now < duration:
        if mission == "rehandle":
            _rehandle(script)
        elif mission == "cleanup":
            _cleanup(script)
        else:
            _buckets(script, mission)
            _truck_change(script, rng.random())
    script.finish()


def _rehandle(script: Script) -> None:
    """Re-handling at a stockpile: a few buckets, then a long wait for the next truck."""
    for _ in range(int(script.rng.integers(2, 4))):
        script.loading(long=False)
    script.dormant(script.u(90, 300))


def _cleanup(script: Script) -> None:
    """A truck, then the site cleaned of what was dropped."""
    rng = script.rng
    for _ in range(int(rng.integers(2, 4))):
        script.loading(long=False)
    for _ in range(int(rng.integers(2, 6))):
        script.cleaning()
    if rng.random() < 0.3:
        script.dormant(script.u(15, 60))


def _buckets(script: Script, mission: str) -> None:
    """One receiver's buckets: a truck (short), carries (long), carries of 22-38 m
    loaded distance (medium: r on both sides of psi); mixed: a truck or carries."""
    rng = script.rng
    if mission == "medium":
        for _ in range(int(rng.integers(2, 5))):
            script.loading(long=False, medium=True)
    elif mission == "short" or (mission == "mixed" and rng.random() < 0.5):
        for _ in range(int(rng.integers(3, 7))):     # one truck
            script.loading(long=False)
    else:
        for _ in range(int(rng.integers(2, 5))):
            script.loading(long=True)


def _truck_change(script: Script, pause: float) -> None:
    """Between receivers, by ``pause`` (a draw in 0..1): clean the site, wait, or drive
    about."""
    if pause < 0.35:
        for _ in range(int(script.rng.integers(1, 4))):
            script.cleaning()
    elif pause < 0.7:
        script.dormant(script.u(20, 120))
    elif pause < 0.85:
        script.unspecified()
    else:
        script.cleaning()
        script.dormant(script.u(15, 60))
