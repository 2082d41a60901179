"""A cycle's bounds and fuel, pinned by their definitions (docs/method.md, Parameters):
a cycle starts at its first event and ends at the NEXT event (the one after its last,
which starts whatever comes next; the end of data for the last cycle of a stream), and
its fuel is the fuel burnt between its start and its end. (The ranking of options:
tests/test_profiles.py.)"""

from __future__ import annotations

import numpy as np
import pytest

from agent.cycles import matcher
from agent.events.detector import Event
from agent.identifier import Identifier
from agent.simulate.generate import Scenario, simulate
from tests.conftest import profile_of, samples_of

IMPLEMENTATIONS = [False] + ([True] if matcher.available() else [])

#: dormant, loading, two cleaning and one more dormant cycle, then an f
WORD = "dafllbfbufubfbudaf"


@pytest.mark.parametrize("compiled", IMPLEMENTATIONS)
def test_a_cycle_ends_at_the_next_event_and_burns_the_fuel_between(profile, compiled):
    rng = np.random.default_rng(5)
    # irregular times and fuel: no two gaps alike, so an end taken one event early or
    # late, or fuel counted from another event, cannot agree by chance
    t = 1000.0 + np.cumsum(rng.uniform(0.5, 9.0, len(WORD)))
    fuel = 40.0 + np.cumsum(rng.uniform(0.001, 0.05, len(WORD)))
    ident = Identifier(profile, compiled=compiled)
    events = [Event(float(t[i]), x, False, float(i), float(fuel[i]), 0.0)
              for i, x in enumerate(WORD)]
    cycles = ident._push(events)
    assert [c.kind for c in cycles] == ["dormant", "short_loading", "cleaning", "cleaning",
                                        "dormant"]
    i = 0
    for c in cycles:
        i = WORD.index(c.events, i)
        nxt = i + len(c.events)
        assert c.start == t[i]
        assert c.end == t[nxt], (c.kind, c.end, t[nxt - 1], t[nxt])
        assert c.fuel == pytest.approx(fuel[nxt] - fuel[i], abs=1e-5)
        assert c.duration == pytest.approx(t[nxt] - t[i], abs=1e-3)
        i = nxt


def _burnt(t: np.ndarray, rate_lph: np.ndarray):
    """The fuel (l) burnt from a to b by the log's own fuel rate, trapezoids over the
    samples (None where the rate has a gap inside)."""
    ok = np.isfinite(rate_lph)
    r = np.where(ok, rate_lph, 0.0) / 3600.0
    cum = np.concatenate(([0.0], np.cumsum((r[1:] + r[:-1]) / 2 * np.diff(t))))
    bad = np.concatenate(([0], np.cumsum(~ok[1:] | ~ok[:-1])))

    def burnt(a: float, b: float) -> float | None:
        ia, ib = np.searchsorted(t, [a, b])
        if bad[min(ib, len(t) - 1)] != bad[max(ia - 1, 0)]:
            return None
        return float(np.interp(b, t, cum) - np.interp(a, t, cum))
    return burnt


#: two hydraulic families and three rates: what the simulator knows, what the
#: identifier found
SIMS = [(11, None, "margin"), (12, 10.0, "lineloss"), (13, 50.0, "margin")]


@pytest.mark.parametrize("seed,rate,hyd", SIMS)
def test_cycles_end_and_burn_as_the_simulator_says(seed, rate, hyd):
    sim = simulate(Scenario("b", "intermediate", "gravel", "short", duration=600,
                            seed=seed, rate_hz=rate, hydraulics=hyd))
    ident = Identifier(profile_of(sim))
    cycles = ident.update(samples_of(sim)) + ident.flush()
    burnt = _burnt(sim.columns["t"], sim.columns["fuel_rate"])
    # fuel: the log's fuel rate integrated over the cycle, within 1% (the identifier
    # cleans the signal; a gap inside a cycle leaves it out of the comparison)
    checked = 0
    for c in cycles:
        want = burnt(c.start, c.end)
        if want is not None and want > 0.005:
            assert c.fuel == pytest.approx(want, rel=0.01), (c.kind, c.start, c.end)
            checked += 1
    assert checked >= 0.6 * len(cycles) and checked >= 10
    # ends: against the truth's cycle of the same kind that starts nearest; the next
    # event comes within about a second of where the simulator ended the cycle
    ends = []
    for c in cycles:
        same = [r for r in sim.truth if r["kind"] == c.kind]
        if same:
            r = min(same, key=lambda r: abs(r["start"] - c.start))
            if abs(r["start"] - c.start) < 10:
                ends.append(c.end - r["end"])
    d = np.array(ends)
    assert len(d) >= 10
    assert abs(float(np.median(d))) < 1.0, np.median(d)
    assert float(np.quantile(np.abs(d), 0.9)) < 1.5, np.quantile(np.abs(d), 0.9)
    assert float(np.max(np.abs(d))) < 5.0


@pytest.mark.parametrize("seed,rate,hyd", SIMS)
def test_r_is_bounded_by_the_travel_and_signed_as_the_truth(seed, rate, hyd):
    """r is the net signed travel from the fill to the dump: never more than the
    distance driven over the cycle either way, and negative where the truth is (a
    V-cycle backed out further than it drove on: docs/method.md)."""
    sim = simulate(Scenario("r", "intermediate", "gravel", "short", duration=600,
                            seed=seed, rate_hz=rate, hydraulics=hyd))
    prof = profile_of(sim)
    ident = Identifier(prof)
    cycles = ident.update(samples_of(sim)) + ident.flush()
    t = sim.columns["t"]
    speed = np.nan_to_num(sim.columns["shaft_speed"]) * prof.metres_per_shaft_rad
    cum = np.concatenate(([0.0], np.cumsum((speed[1:] + speed[:-1]) / 2 * np.diff(t))))
    loading = [c for c in cycles if c.distance is not None]
    assert len(loading) >= 10
    for c in loading:
        travel = float(np.interp(c.end, t, cum) - np.interp(c.start, t, cum))
        assert -travel - 0.5 <= c.distance <= travel + 0.5, (c.start, c.distance, travel)
    truth = {round(r["start"]): r["distance"] for r in sim.truth if "distance" in r}
    near = [(c.distance, truth[k]) for c in loading
            for k in [min(truth, key=lambda k: abs(k - c.start))] if abs(k - c.start) < 5]
    assert near and max(abs(a - b) for a, b in near) < 2.5
