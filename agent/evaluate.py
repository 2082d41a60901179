"""Score the identifier against ground truth (simulated logs), like the paper's Table 1.

A true cycle is detected when an identified cycle of the same kind overlaps
it with intersection-over-union >= 0.5 (one-to-one, greedy by IoU). An
identified cycle that matches no true cycle of its kind is a false cycle.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field

from agent.identifier import Cycle

__all__ = ["Score", "score", "iou", "KINDS", "format_table"]

KINDS = ("short_loading", "long_loading", "cleaning", "dormant")

#: The identifier as published: figures 6-8 (``--patterns paper``) with these settings,
#: which switch off the detector extensions (no unload hysteresis, v > 0 for rule 6,
#: no relaxed loading events, no reversal candidates, the mean of (11) and no margin).
#: r is measured from the l's stamp and v is 0 in neutral. Only the stillness tolerance
#: stays (with the exact equality of rule (1) a flickering sensor never lets a machine be
#: dormant, which would flatter the paper's automata), and so do two readings of the
#: rules where the paper says nothing: a log that starts at rest makes its first drive
#: forward an f, and the sample of a u is not still.
PAPER_SETTINGS = {"unload_rearm": 0.0, "load_forward_leg": False, "weak_load_window": 0.0,
                  "reversal_dip_speed": 0.0, "load_method": "paper", "r_from_pile": False,
                  "neutral_coasting": False}
LOADING = ("short_loading", "long_loading")


def iou(a0: float, a1: float, b0: float, b1: float) -> float:
    inter = max(0.0, min(a1, b1) - max(a0, b0))
    union = max(a1, b1) - min(a0, b0)
    return inter / union if union > 0 else 0.0


@dataclass
class Score:
    name: str
    true: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    found: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    identified: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    false: int = 0
    invented: int = 0            # work cycles identified inside unspecified / dormant truth
    load_err: list[float] = field(default_factory=list)   # (estimate - truth) / max_load
    #: (estimate - truth) / load_sd of the loading cycles whose load came with a load_sd
    load_z: list[float] = field(default_factory=list)
    split_ok: int = 0
    split_n: int = 0
    missed: list[tuple[str, float, float]] = field(default_factory=list)
    #: per simulator flag (agent.simulate.scenario.FLAGS): true cycles with it, found
    flag_true: dict[str, int] = field(default_factory=dict)
    flag_found: dict[str, int] = field(default_factory=dict)
    #: loading cycles found: (true kind, estimated r - true r) in m
    r_err: list[tuple[str, float]] = field(default_factory=list)

    def merge(self, other: Score) -> None:
        for k in KINDS:
            self.true[k] += other.true[k]
            self.found[k] += other.found[k]
            self.identified[k] += other.identified[k]
        self.false += other.false
        self.invented += other.invented
        self.load_err += other.load_err
        self.load_z += other.load_z
        self.split_ok += other.split_ok
        self.split_n += other.split_n
        self.missed += other.missed
        for f, n in other.flag_true.items():
            self.flag_true[f] = self.flag_true.get(f, 0) + n
            self.flag_found[f] = self.flag_found.get(f, 0) + other.flag_found.get(f, 0)
        self.r_err += other.r_err

    def flag_recall(self, flag: str) -> float:
        n = self.flag_true.get(flag, 0)
        return self.flag_found.get(flag, 0) / n if n else 1.0

    def r_median_error(self, kind: str = "short_loading") -> float:
        """Median |estimated r - true r| (m) over the loading cycles of ``kind`` found."""
        e = [abs(x) for k, x in self.r_err if k == kind]
        return statistics.median(e) if e else float("nan")

    def n_true(self, kinds=KINDS) -> int:
        return sum(self.true[k] for k in kinds)

    def detection(self, kinds=KINDS) -> float:
        n = self.n_true(kinds)
        return sum(self.found[k] for k in kinds) / n if n else 1.0

    def false_rate(self) -> float:
        n = self.n_true()
        return self.false / n if n else 0.0

    def load_rmse(self) -> float:
        e = self.load_err
        return math.sqrt(sum(x * x for x in e) / len(e)) if e else float("nan")

    def band_coverage(self, z: float = 1.6449) -> float:
        """Share of the true loads within +-z load_sd of the estimate (NaN: none)."""
        if not self.load_z:
            return math.nan
        return sum(abs(x) <= z for x in self.load_z) / len(self.load_z)

    def split_accuracy(self) -> float:
        return self.split_ok / self.split_n if self.split_n else 1.0


def score(name: str, cycles: list[Cycle], truth: list[dict], max_load: float) -> Score:
    """Compare identified ``cycles`` with ``truth`` records (kind, start, end[, load])."""
    sc = Score(name)
    _count(sc, cycles, truth)
    used_c: set[int] = set()
    used_t: set[int] = set()
    for i, j in _matches(cycles, truth):
        used_c.add(i)
        used_t.add(j)
        _credit(sc, cycles[i], truth[j], max_load)
    sc.false = len(cycles) - len(used_c)
    for j, tr in enumerate(truth):
        if j not in used_t and tr["kind"] in KINDS:
            sc.missed.append((tr["kind"], tr["start"], tr["end"]))
    _score_split(sc, cycles, truth)
    sc.invented = sum(_invented(c, truth) for c in cycles)
    return sc


def _count(sc: Score, cycles: list[Cycle], truth: list[dict]) -> None:
    """The true cycles (and their flags) and the identified cycles, per kind."""
    for tr in truth:
        if tr["kind"] in sc.true:
            sc.true[tr["kind"]] += 1
            for f in tr.get("flags", ()):
                sc.flag_true[f] = sc.flag_true.get(f, 0) + 1
                sc.flag_found.setdefault(f, 0)
    for c in cycles:
        if c.kind in sc.identified:
            sc.identified[c.kind] += 1


def _matches(cycles: list[Cycle], truth: list[dict]) -> list[tuple[int, int]]:
    """Greedy one-to-one matching, same kind, IoU >= 0.5, best IoU first: (cycle index,
    truth index) pairs."""
    pairs = []
    for i, c in enumerate(cycles):
        for j, tr in enumerate(truth):
            if tr["kind"] == c.kind:
                o = iou(c.start, c.end, tr["start"], tr["end"])
                if o >= 0.5:
                    pairs.append((o, i, j))
    pairs.sort(reverse=True)
    used_c: set[int] = set()
    used_t: set[int] = set()
    out = []
    for _, i, j in pairs:
        if i in used_c or j in used_t:
            continue
        used_c.add(i)
        used_t.add(j)
        out.append((i, j))
    return out


def _credit(sc: Score, c: Cycle, tr: dict, max_load: float) -> None:
    """A true cycle found: its kind and flags, and the errors of r and the load."""
    sc.found[tr["kind"]] += 1
    for f in tr.get("flags", ()):
        sc.flag_found[f] += 1
    if c.kind in LOADING and c.distance is not None and tr.get("distance") is not None:
        sc.r_err.append((tr["kind"], c.distance - tr["distance"]))
    if c.kind in LOADING and c.load is not None and tr.get("load") is not None:
        sc.load_err.append((c.load - tr["load"]) / max_load)
        if c.load_sd:
            sc.load_z.append((c.load - tr["load"]) / c.load_sd)


def _score_split(sc: Score, cycles: list[Cycle], truth: list[dict]) -> None:
    """The short/long split on loading cycles matched by time alone."""
    for c in cycles:
        if c.kind not in LOADING:
            continue
        best = max(((iou(c.start, c.end, tr["start"], tr["end"]), tr) for tr in truth
                    if tr["kind"] in LOADING), default=None, key=lambda x: x[0])
        if best is not None and best[0] >= 0.5:
            sc.split_n += 1
            sc.split_ok += best[1]["kind"] == c.kind


def _invented(c: Cycle, truth: list[dict]) -> bool:
    """A work cycle lying mostly inside an unspecified or dormant true stretch."""
    if c.kind == "dormant":
        return False
    dur = max(c.end - c.start, 1e-9)
    for tr in truth:
        if tr["kind"] in ("unspecified", "dormant"):
            inter = max(0.0, min(c.end, tr["end"]) - max(c.start, tr["start"]))
            if inter / dur > 0.5:
                return True
    return False


#: what the table's columns hold, printed under it
TABLE_LEGEND = (
    "short, long, cleaning, dormant: cycles identified (true cycles) of that kind; "
    "detect: true cycles\n"
    "found by an identified cycle of their kind (IoU >= 0.5); false: identified cycles "
    "matching no\n"
    "true one; load%: RMS error of the bucket load, % of max_load (- : no loading "
    "cycle to score)")


def format_table(scores: list[Score], total: Score, paper_loads: Score | None = None) -> str:
    head = (f"{'scenario':<28} {'short':>9} {'long':>9} {'cleaning':>9} {'dormant':>9} "
            f"{'detect':>7} {'false':>6} {'load%':>6}")
    lines = [head, "-" * len(head)]

    def cell(s: Score, k: str) -> str:
        return f"{s.found[k]} ({s.true[k]})"

    def row(s: Score) -> str:
        rm = s.load_rmse()
        return (f"{s.name:<28} {cell(s, 'short_loading'):>9} {cell(s, 'long_loading'):>9} "
                f"{cell(s, 'cleaning'):>9} {cell(s, 'dormant'):>9} {s.detection():>7.1%} "
                f"{s.false:>6} {'-' if math.isnan(rm) else f'{rm:.1%}':>6}")

    lines += [row(s) for s in scores]
    lines.append("-" * len(head))
    lines.append(row(total))
    lines += [TABLE_LEGEND, ""]
    lines.append(f"detection ratio      {total.detection():.1%} of {total.n_true()} true cycles "
                 f"(worst scenario {min(s.detection() for s in scores):.1%})")
    lines.append(f"false cycles         {total.false} ({total.false_rate():.1%} of true cycles); "
                 f"invented in unspecified/dormant stretches: {total.invented}")
    lines.append(f"bucket load RMSE     {total.load_rmse():.2%} of max_load "
                 f"over {len(total.load_err)} loading cycles")
    if paper_loads is not None:
        lines.append(f"  paper eq. (9)-(12) {paper_loads.load_rmse():.2%} of max_load "
                     "(without the standby-margin correction)")
    if total.load_z:
        lines.append(f"  load_sd band       true load within the 90% band in "
                     f"{total.band_coverage():.1%}, within 1 sd in "
                     f"{total.band_coverage(1.0):.1%} of {len(total.load_z)}")
    lines.append(f"short/long split     {total.split_accuracy():.1%} correct "
                 f"over {total.split_n} loading cycles")
    rs = total.r_median_error("short_loading")
    if not math.isnan(rs):
        lines.append(f"r median error       {rs:.2f} m over "
                     f"{sum(k == 'short_loading' for k, _ in total.r_err)} short loading "
                     f"cycles")
    for f in sorted(total.flag_true):
        lines.append(f"flag {f:<15} {total.flag_recall(f):.1%} of {total.flag_true[f]} "
                     f"true cycles found")
    return "\n".join(lines)
