"""One simulated log: machine + operator + material + mission -> columns, profile, truth."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent.simulate.machine import (
    FINE_HZ,
    MachineSpec,
    lift_friction,
    lift_frictions,
    oil_warmup,
    random_machine,
    render,
)
from agent.simulate.scenario import MATERIALS, OPERATORS, build_mission, operator
from agent.simulate.script import Script
from shared import duck
from shared.signals import COLUMNS, LOG_COLUMNS, Samples

__all__ = ["Scenario", "SimulatedLog", "simulate", "write_log", "PAPER_SCENARIOS",
           "FAMILY_SCENARIOS", "SCENARIO_SETS"]


@dataclass(frozen=True)
class Scenario:
    """What to simulate. ``rate_hz`` 0 draws a rate in 10-50 Hz; ``max_load`` 0 draws 3-10 t."""

    name: str
    operator: str = "experienced"
    material: str = "gravel"
    mission: str = "short"
    duration: float = 1800.0
    rate_hz: float = 0.0
    max_load: float = 0.0
    slope_roll: float = 0.0      # probability of rolling back from the pile, forward selected
    stop_prob: float = 0.25      # probability of a stop during a long carry
    seed: int = 0
    machine_id: str | None = None
    operator_id: str | None = None
    #: the pressure sensor's hydraulics: "margin" (load-sensing pump pressure) or
    #: "lineloss" (lift pressure plus a few bar); see MachineSpec.hydraulics
    hydraulics: str = "margin"
    #: deg C of the hydraulic oil: lift friction falls as the oil warms (None: no
    #: friction, the physics of earlier releases)
    oil_temp: float | None = None
    #: deg C the oil warms toward from ``oil_temp`` during the run (a cold start; None:
    #: it stays at ``oil_temp``), with the time constant ``warm_tau`` s
    warm_to: float | None = None
    warm_tau: float = 900.0
    #: how the lift friction falls with the oil temperature: "exponential" or "linear"
    #: (agent.simulate.machine.FRICTION_LAWS)
    friction: str = "exponential"
    #: draw the machine from this seed instead of ``seed``: one machine, many runs
    machine_seed: int | None = None
    #: disturbances added on top of the operator's habits (agent.simulate.scenario.FLAGS),
    #: each drawn per cycle with ``flag_prob`` from a stream of their own
    flags: tuple[str, ...] = ()
    flag_prob: float = 0.5
    #: s, the range of a stop during a long carry (stop_prob)
    stop_time: tuple[float, float] = (7.0, 25.0)
    #: m, the range of true loaded distances r of the "medium" mission
    medium_r: tuple[float, float] = (22.0, 38.0)


#: Evaluation scenarios shaped like the paper's Table 1, plus its failure modes.
PAPER_SCENARIOS = tuple(
    [Scenario(f"{mat}/{op}/short", op, mat, "short") for mat in MATERIALS for op in OPERATORS]
    + [Scenario(f"gravel/{op}/long", op, "gravel", "long") for op in OPERATORS]
    + [Scenario("gravel/mixed", "intermediate", "gravel", "mixed"),
       Scenario("shot_rock/slope", "intermediate", "shot_rock", "short", slope_roll=0.5),
       Scenario("gravel/long/stops", "beginner", "gravel", "long", stop_prob=0.8)]
)

#: The cycles the paper's scenarios do not stress: cleanings emptied in steps, logs whose
#: first cycle starts within seconds, loading on a slope with roll-backs combined with one
#: more disturbance each, loaded distances either side of psi and buckets shaken across
#: xi while dumping. Every log starts with forward selected (quick_start).
_ROLL = ("hauler_stop", "pile_toggle", "fill_shake", "bu", "late_lift", "early_tip")
FAMILY_SCENARIOS = tuple(
    [Scenario(f"cleaning/stepwise/{op}", op, mat, "cleanup", flags=("stepwise_dump",
              "quick_start"), flag_prob=0.8)
     for op, mat in (("experienced", "gravel"), ("intermediate", "shot_rock"),
                     ("beginner", "gravel"))]
    + [Scenario(f"slope/rollback+{f}", op, mat, "short", flags=("rollback", f, "quick_start"),
                flag_prob=0.7)
       for f, op, mat in zip(_ROLL, ("intermediate", "beginner", "experienced") * 2,
                             ("shot_rock", "gravel") * 3, strict=True)]
    + [Scenario("psi/medium", "intermediate", "gravel", "medium", flags=("quick_start",)),
       Scenario("dump/xi_shake", "beginner", "shot_rock", "mixed",
                flags=("xi_shake", "stepwise_dump", "quick_start"), flag_prob=0.6)]
)

#: ``loader-agent evaluate --set NAME``
SCENARIO_SETS = {"paper": PAPER_SCENARIOS, "families": FAMILY_SCENARIOS}


@dataclass
class SimulatedLog:
    scenario: Scenario
    machine: MachineSpec
    rate_hz: float
    columns: dict[str, np.ndarray]
    truth: list[dict]

    def samples(self):
        """The log's sensor columns as Samples (what a reader of the CSV gives)."""
        c = self.columns
        return Samples.from_columns({**{f: c[f].astype(float) for f in COLUMNS},
                                     "operator": c["operator"], "oil_temp": c.get("oil_temp")})


def simulate(sc: Scenario) -> SimulatedLog:
    rng = np.random.default_rng(sc.seed)
    # the same machine in several runs (a calibration run and the logs evaluated after
    # it): drawn from its own seed
    spec = random_machine(rng if sc.machine_seed is None else
                          np.random.default_rng(sc.machine_seed), sc.machine_id,
                          sc.max_load or None)
    if sc.hydraulics != "margin" or sc.oil_temp is not None:
        # drawn apart from the main stream: the other draws stay as they were
        extra = np.random.default_rng([sc.seed if sc.machine_seed is None
                                       else sc.machine_seed, 7])
        friction = 0.0 if sc.oil_temp is None else lift_friction(sc.oil_temp, sc.friction)
        spec = dataclasses.replace(spec, hydraulics=sc.hydraulics,
                                   line_loss=float(extra.uniform(2.0, 6.0)),
                                   lift_friction=friction)
    rate = sc.rate_hz or float(rng.choice([10.0, 20.0, 25.0, 50.0]))
    script = Script(spec, operator(sc.operator), MATERIALS[sc.material], rng,
                    slope_roll=sc.slope_roll, stop_prob=sc.stop_prob, flags=tuple(sc.flags),
                    flag_prob=sc.flag_prob, flag_rng=np.random.default_rng([sc.seed, 13]),
                    stop_time=(sc.stop_time[0], sc.stop_time[1]),
                    medium_r=(sc.medium_r[0], sc.medium_r[1]))
    build_mission(script, sc.mission, sc.duration)
    tracks = script.tracks()
    if sc.oil_temp is not None and sc.warm_to is not None:
        grid = np.arange(tracks["v"].shape[0]) / FINE_HZ
        temp = oil_warmup(grid, sc.oil_temp, sc.warm_to, sc.warm_tau)
        tracks["lift_friction"] = lift_frictions(temp, sc.friction)
    cols = render(spec, tracks, rng, rate)
    if sc.oil_temp is not None:
        cols["oil_temp"] = _oil_sensor(sc, cols["t"])
    # true loaded distance r from the true velocity
    cum = np.concatenate(([0.0], np.cumsum(tracks["v"][1:] + tracks["v"][:-1]) / (2 * FINE_HZ)))
    for rec in script.truth:
        if "t_fill" in rec:
            i0, i1 = (int(rec.pop(k) * FINE_HZ) for k in ("t_fill", "t_dump"))
            rec["distance"] = round(float(cum[min(i1, len(cum) - 1)] - cum[i0]), 2)
            if rec.pop("medium", False):   # short or long by r against psi (section 4.3.1)
                rec["kind"] = "long_loading" if rec["distance"] > 30.0 else "short_loading"
        rec["start"] = round(rec["start"], 3)
        rec["end"] = round(rec["end"], 3)
    op_id = sc.operator_id or sc.operator
    cols["operator"] = np.full(cols["t"].shape[0], op_id)
    return SimulatedLog(sc, spec, rate, cols, script.truth)


#: deg C: the oil-temperature sensor's noise, before J1939's 1 degC resolution (SPN 1638)
OIL_SENSOR_SD = 0.3


def _oil_sensor(sc: Scenario, t: np.ndarray) -> np.ndarray:
    assert sc.oil_temp is not None
    """The oil-temperature column at the sample times ``t`` (s from the run's start): the
    true temperature, a little noise (a stream of its own: the other columns stay as they
    were), to the whole degree."""
    true = (np.full(t.shape[0], sc.oil_temp) if sc.warm_to is None else
            oil_warmup(t, sc.oil_temp, sc.warm_to, sc.warm_tau))
    noise = np.random.default_rng([sc.seed, 17]).normal(0.0, OIL_SENSOR_SD, t.shape[0])
    return np.round(true + noise)


#: the columns of a written log, in order (shared/signals.py); an optional one the
#: simulated run does not have (oil_temp without an oil temperature) is left out
COLUMN_ORDER = LOG_COLUMNS


def write_log(log: SimulatedLog, out_dir: str | Path, stem: str = "log",
              fmt: str = "csv") -> dict[str, Path]:
    """Write ``<stem>.csv|parquet``, ``<stem>.profile.toml`` and ``<stem>.truth.jsonl``."""

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"log": out / f"{stem}.{fmt}", "profile": out / f"{stem}.profile.toml",
             "truth": out / f"{stem}.truth.jsonl"}
    con = duck.connect()
    try:
        arrays = {c: log.columns[c] for c in COLUMN_ORDER if c in log.columns}
        arrays["operator"] = arrays["operator"].astype(str)
        con.register("sim", arrays)  # DuckDB scans numpy columns directly
        target = str(paths["log"]).replace("'", "''")
        opts = "FORMAT parquet" if fmt == "parquet" else "FORMAT csv, HEADER"
        con.execute(f"COPY (SELECT * FROM sim) TO '{target}' ({opts})")
    finally:
        con.close()
    paths["profile"].write_text(log.machine.profile_toml(), encoding="utf-8")
    paths["known"] = out / f"{stem}.known.csv"
    write_known(log, paths["known"])
    with paths["truth"].open("w", encoding="utf-8") as fh:
        for rec in log.truth:
            fh.write(json.dumps(rec) + "\n")
    return paths


def write_known(log: SimulatedLog, path: str | Path, slack: float = 1.5,
                scale_sd: float = 0.01) -> None:
    """The weighed buckets of the log's loading cycles as noted in the field, for
    ``loader-agent calibrate``: start and end each up to ``slack`` s off, the load as a
    scale with ``scale_sd`` relative noise reads it."""
    rng = np.random.default_rng([log.scenario.seed, 11])
    with Path(path).open("w", encoding="utf-8") as fh:
        fh.write("start,end,load\n")
        for r in log.truth:
            if r["kind"].endswith("loading") and r.get("load"):
                s0 = r["start"] + rng.uniform(-slack, slack)
                s1 = r["end"] + rng.uniform(-slack, slack)
                m = r["load"] * (1 + rng.normal(0, scale_sd))
                fh.write(f"{s0:.1f},{s1:.1f},{m:.3f}\n")
