"""The health checks scored against ground truth (``evaluate --faults``, docs/health.md).

Each simulated log is identified healthy (every finding on it is false) and once with
each fault of agent/simulate/faults.py put in from ``at`` s on: the fault is flagged
when a finding it expects is raised, its delay is the log time from the fault's start
to the end of the window that raised it, and the estimates it nulled are the loads
(distances) of the loading cycles after its start that came out null.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agent.health import RESTS_ON, Finding
from agent.identifier import Cycle, Identifier
from agent.simulate.faults import apply_fault
from shared.profile import MachineProfile
from shared.signals import COLUMNS, Samples

__all__ = ["FaultScore", "decimate", "fault_run", "format_faults", "healthy_run"]

#: s of log fed at a time: the log time a finding is raised at is known to this
FEED = 10.0


@dataclass
class FaultScore:
    fault: str
    runs: int = 0
    flagged: int = 0
    delays: list[float] = field(default_factory=list)
    loads: int = 0
    loads_null: int = 0
    distances: int = 0
    distances_null: int = 0

    def rate(self) -> float:
        return self.flagged / self.runs if self.runs else math.nan


def decimate(cols: dict[str, np.ndarray], rate_hz: float, to_hz: float) -> dict[str, np.ndarray]:
    """Every k-th row of a log sampled at ``rate_hz``, for one at ``to_hz`` (k a whole number)."""
    k = max(1, round(rate_hz / to_hz))
    return {name: a[::k] for name, a in cols.items()}


def _run(cols: dict[str, np.ndarray], profile: MachineProfile) -> tuple[
        list[tuple[float, Finding]], list[Cycle]]:
    """Identify, fed FEED s at a time: (log time each finding was raised by, finding)."""
    s = Samples.from_columns({k: np.asarray(cols[k], dtype=float) for k in COLUMNS})
    ident = Identifier(profile)
    cycles: list[Cycle] = []
    raised: list[tuple[float, Finding]] = []
    t = s.t
    edges = np.searchsorted(t, np.arange(t[0], t[-1] + FEED, FEED))
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        seen = len(ident.findings)
        cycles += ident.update(s.slice(int(a), int(b)))
        raised += [(float(t[b - 1]), f) for f in ident.findings[seen:]]
    seen = len(ident.findings)
    cycles += ident.flush()
    raised += [(float(t[-1]), f) for f in ident.findings[seen:]]
    return raised, cycles


def healthy_run(cols: dict[str, np.ndarray], profile: MachineProfile) -> list[Finding]:
    """The findings on a healthy log (every one is false)."""
    return [f for _, f in _run(cols, profile)[0]]


def fault_run(cols: dict[str, np.ndarray], profile: MachineProfile, name: str, at: float,
              sc: FaultScore, seed: int = 0) -> list[Finding]:
    """Put fault ``name`` into a copy of ``cols`` at ``at`` s, identify, score into ``sc``;
    returns the findings that are not the fault's (false ones)."""
    cols = {k: np.array(v, copy=True) for k, v in cols.items()}
    truth = apply_fault(cols, name, at, seed)
    t0 = float(cols["t"][0]) + at
    raised, cycles = _run(cols, profile)
    expect = {tuple(e) for e in truth["expect"]}   # type: ignore[attr-defined]
    hits = [r for r, f in raised if (f.signal, f.fault) in expect]
    sc.runs += 1
    if hits:
        sc.flagged += 1
        sc.delays.append(max(0.0, min(hits) - t0))
    signals = {s for s, _ in expect}
    after = [c for c in cycles if c.start >= t0 and c.kind.endswith("loading")]
    if signals & set(RESTS_ON["load"]):
        sc.loads += len(after)
        sc.loads_null += sum(c.load is None for c in after)
    if signals & set(RESTS_ON["distance"]):
        sc.distances += len(after)
        sc.distances_null += sum(c.distance is None for c in after)
    related = {s for s, _ in expect} | _related(name)
    return [f for _, f in raised if f.signal not in related]


def _related(name: str) -> set[str]:
    """Signals a fault may rightly flag besides its own: the sign rule takes a fill's
    direction from the speed, so a speed fault may reach the direction."""
    if name.startswith("speed"):
        return {"direction"}
    return set()


def format_faults(scores: list[FaultScore], false_healthy: int, healthy_logs: int,
                  false_faulty: int) -> str:
    lines = [f"{'fault':20s} {'runs':>5s} {'flagged':>8s} {'delay med':>9s} {'delay max':>9s} "
             f"{'loads nulled':>13s} {'dist nulled':>12s}"]
    for s in scores:
        med = f"{float(np.median(s.delays)):.0f} s" if s.delays else "-"
        mx = f"{max(s.delays):.0f} s" if s.delays else "-"
        ln = f"{s.loads_null}/{s.loads}" if s.loads else "-"
        dn = f"{s.distances_null}/{s.distances}" if s.distances else "-"
        lines.append(f"{s.fault:20s} {s.runs:5d} {s.rate():8.0%} {med:>9s} {mx:>9s} "
                     f"{ln:>13s} {dn:>12s}")
    lines.append(f"false findings: {false_healthy} on {healthy_logs} healthy logs, "
                 f"{false_faulty} on other signals of the faulty ones")
    return "\n".join(lines)
