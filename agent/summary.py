"""Usage summary of one log: the paper's figure 14 (time share) and table 2 (productivity)."""

from __future__ import annotations

from collections import defaultdict

import msgspec
import numpy as np

from agent.estimates.uncertainty import Z90
from agent.health import Finding
from agent.identifier import Cycle
from shared.signals import OperatorColumn, Samples

__all__ = ["Summary", "summarize", "format_summary", "KIND_ORDER"]

KIND_ORDER = ("short_loading", "long_loading", "cleaning", "dormant")


class OperatorFigures(msgspec.Struct):
    operator: str
    hours: float
    tonnes: float
    fuel: float
    tonnes_per_hour: float | None
    tonnes_per_litre: float | None


class Summary(msgspec.Struct):
    hours: float
    fuel: float
    time_share: dict[str, float]          # kind (and "unspecified") -> share of the log's time
    cycles: dict[str, int]
    cycles_per_hour: dict[str, float]
    tonnes: float
    tonnes_per_hour: float | None
    tonnes_per_litre: float | None
    mean_load: float | None
    operators: list[OperatorFigures]
    #: t and t/h: two-sided 90% bands of tonnes and tonnes_per_hour (+-1.645 x the
    #: root-sum-square of the cycles' load_sd; None where a load has no load_sd)
    tonnes_band: float | None = None
    tonnes_per_hour_band: float | None = None
    #: the health findings of the log (agent/health.py); with one on fuel_rate the t/l
    #: figures are None
    findings: list[Finding] = []
    #: loading cycles with a load (weighed by the pressure), and without one (unknown:
    #: the load rests on a signal under a finding); tonnes counts the weighed only
    loads_weighed: int = 0
    loads_unknown: int = 0


def _time_and_fuel(t: np.ndarray, fuel_rate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(seconds, litres of fuel) of each sample: its time since the previous one and the
    fuel used in it."""
    dt = np.diff(t, prepend=t[0])
    fr = np.nan_to_num(fuel_rate, nan=0.0)
    return dt, fr * dt / 3600.0


def _operator_figures(op: OperatorColumn, dt: np.ndarray, fuel: np.ndarray,
                      cycles: list[Cycle]) -> list[OperatorFigures]:
    """A row per operator met in the samples, by name ("" for the rows without one)."""
    labels = [*op.names, ""]
    inv = op.codes.astype(np.intp)
    inv[inv < 0] = len(op.names)                  # no operator: the "" at the end
    rows = np.bincount(inv, minlength=len(labels))
    op_hours = np.bincount(inv, weights=dt, minlength=len(labels)) / 3600.0
    op_fuel = np.bincount(inv, weights=fuel, minlength=len(labels))
    op_tonnes: defaultdict[str, float] = defaultdict(float)
    for c in cycles:
        if c.load is not None and c.operator is not None:
            op_tonnes[c.operator] += c.load
    ops = []
    for i in sorted((i for i in range(len(labels)) if rows[i]), key=labels.__getitem__):
        h, f, m = float(op_hours[i]), float(op_fuel[i]), op_tonnes.get(labels[i], 0.0)
        ops.append(OperatorFigures(labels[i], round(h, 3), round(m, 2), round(f, 2),
                                   round(m / h, 1) if h > 0 else None,
                                   round(m / f, 2) if f > 0 else None))
    return ops


def summarize(samples: Samples, cycles: list[Cycle],
              findings: list[Finding] | None = None) -> Summary:
    t = samples.t
    total_s = float(t[-1] - t[0]) if len(t) else 0.0
    dt, fuel = _time_and_fuel(t, samples.fuel_rate)
    hours = total_s / 3600.0
    busy: defaultdict[str, float] = defaultdict(float)
    count: defaultdict[str, int] = defaultdict(int)
    for c in cycles:
        busy[c.kind] += c.end - c.start
        count[c.kind] += 1
    kinds = list(KIND_ORDER) + sorted(k for k in busy if k not in KIND_ORDER)
    share = {k: (busy[k] / total_s if total_s else 0.0) for k in kinds}
    share["unspecified"] = max(0.0, 1.0 - sum(share.values()))
    loads = [c.load for c in cycles if c.load is not None]
    sds = [c.load_sd for c in cycles if c.load is not None]
    known = [x for x in sds if x is not None]
    band = None if len(known) < len(sds) else Z90 * float(np.sqrt(sum(x * x for x in known)))
    tonnes = float(sum(loads))
    fuel_total = float(fuel.sum())
    ops = ([] if samples.operator is None or not len(t)
           else _operator_figures(samples.operator, dt, fuel, cycles))
    findings = list(findings or [])
    fuel_ok = not any(f.signal == "fuel_rate" for f in findings)
    if not fuel_ok:
        ops = [msgspec.structs.replace(o, tonnes_per_litre=None) for o in ops]
    loading = [c for c in cycles if c.kind.endswith("_loading")]
    return Summary(
        hours=round(hours, 3), fuel=round(fuel_total, 2),
        time_share={k: round(v, 4) for k, v in share.items()},
        cycles={k: count[k] for k in kinds},
        cycles_per_hour={k: round(count[k] / hours, 1) if hours else 0.0 for k in kinds},
        tonnes=round(tonnes, 2),
        tonnes_per_hour=round(tonnes / hours, 1) if hours else None,
        tonnes_per_litre=round(tonnes / fuel_total, 2) if fuel_total > 0 and fuel_ok else None,
        mean_load=round(tonnes / len(loads), 2) if loads else None,
        operators=ops,
        tonnes_band=None if band is None else round(band, 2),
        tonnes_per_hour_band=None if band is None or not hours else round(band / hours, 1),
        findings=findings, loads_weighed=sum(c.load is not None for c in loading),
        loads_unknown=sum(c.load is None for c in loading),
    )


def format_summary(s: Summary) -> str:
    lines = []
    if s.findings:
        lines += [f"SENSOR HEALTH: {len(s.findings)} finding(s); figures resting on these "
                  "signals are unknown (docs/health.md)"]
        lines += [f"  {f.signal} {f.fault} since {f.start:.0f} s"
                  + ("" if f.end is None else f" until {f.end:.0f} s") + f": {f.detail}"
                  for f in s.findings]
        lines.append("")
    lines += [f"Usage summary: {s.hours:.2f} h, {s.fuel:.1f} l fuel", "",
             f"{'activity':<16} {'time share':>10} {'cycles':>7} {'per hour':>9}",
             "-" * 45]
    for k, v in s.time_share.items():
        n = s.cycles.get(k)
        lines.append(f"{k:<16} {v:>10.1%} {'' if n is None else n:>7} "
                     f"{'' if n is None else s.cycles_per_hour[k]:>9}")
    lines += ["", f"material moved   {s.tonnes:.1f} t"
              + ("" if s.tonnes_band is None else f" +- {s.tonnes_band:.1f}")
              + (f" (mean bucket {s.mean_load:.2f} t)" if s.mean_load else ""),
              f"loading cycles   {s.loads_weighed} weighed, {s.loads_unknown} load unknown"
              + (" (tonnes, t/h and t/l count the weighed only)" if s.loads_unknown else ""),
              f"productivity     {_fmt(s.tonnes_per_hour, 't/h')}"
              + ("" if s.tonnes_per_hour_band is None or s.tonnes_per_hour is None
                 else f" +- {s.tonnes_per_hour_band:g} (90% band)"),
              f"fuel efficiency  {_fmt(s.tonnes_per_litre, 't/l')}"]
    if s.operators:
        lines += ["", f"{'operator':<16} {'hours':>7} {'tonnes':>8} {'t/h':>7} {'t/l':>6}",
                  "-" * 48]
        for o in s.operators:
            lines.append(f"{o.operator:<16} {o.hours:>7.2f} {o.tonnes:>8.1f} "
                         f"{_fmt(o.tonnes_per_hour, ''):>7} {_fmt(o.tonnes_per_litre, ''):>6}")
    return "\n".join(lines)


def _fmt(x: float | None, unit: str) -> str:
    return "-" if x is None else f"{x:g} {unit}".strip()
