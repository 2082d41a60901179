"""Weighbridge tickets for a simulated log, from its ground truth, and a profile whose
load model is off: material for trying ``fleet-collector tickets import``.

A truck is a run of consecutive true short loading cycles (the mission loads one truck,
then cleans, waits or drives about while the next one comes). Its ticket carries the
true tonnes with the scale's noise, weighed after the drive from the loading point to
the scale: ``transit`` s plus up to ``slack`` s of queueing and manoeuvring, on a scale
clock ``clock_offset`` s off the machine's.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np

__all__ = ["true_trucks", "write_tickets", "biased_profile", "TRANSIT", "SLACK"]

#: s: the drive from the loading point to the scale, and what queueing adds at most
TRANSIT = 120.0
SLACK = 90.0


def true_trucks(truth: list[dict]) -> list[dict]:
    """The true truck loads: {first, last (s, log time), tonnes, buckets} per run of
    consecutive short loading cycles."""
    out: list[dict] = []
    cur: dict | None = None
    for r in truth:
        if r["kind"] == "short_loading" and r.get("load"):
            if cur is None:
                cur = {"first": r["start"], "tonnes": 0.0, "buckets": 0}
                out.append(cur)
            cur["tonnes"] += r["load"]
            cur["buckets"] += 1
            cur["last"] = r["end"]
        else:
            cur = None
    return out


def write_tickets(truth: list[dict], path: str | Path, customer: str, start_time: float,
                  seed: int = 0, scale_sd: float = 0.01, transit: float = TRANSIT,
                  slack: float = SLACK, clock_offset: float | None = None,
                  prefix: str = "W", haulers: int = 6) -> list[dict]:
    """Write the weighbridge CSV of the log's trucks (``start_time``: the Unix time of
    the log's t = 0, the replay's --start-time) and return its rows. Times are written
    in UTC with their offset, tonnes to 10 kg, as a scale prints them."""
    rng = np.random.default_rng([seed, 23])
    if clock_offset is None:
        clock_offset = float(rng.uniform(-10, 10))
    rows = []
    for k, tr in enumerate(true_trucks(truth)):
        at = start_time + tr["last"] + transit + rng.uniform(0, slack) + clock_offset
        rows.append({"weighed_at": at, "net_t": tr["tonnes"] * (1 + rng.normal(0, scale_sd)),
                     "hauler": f"TRK-{1 + k % haulers:02d}", "true_t": tr["tonnes"],
                     "last": start_time + tr["last"]})
    rows.sort(key=lambda r: r["weighed_at"])
    with Path(path).open("w", encoding="utf-8") as fh:
        fh.write("ticket_id,customer,weighed_at,net_t,hauler\n")
        for i, r in enumerate(rows):
            r["ticket_id"] = f"{prefix}{i + 1:06d}"
            when = dt.datetime.fromtimestamp(round(r["weighed_at"]), dt.UTC).isoformat()
            fh.write(f"{r['ticket_id']},{customer},{when},{r['net_t']:.2f},{r['hauler']}\n")
    return rows


def biased_profile(profile_toml: str, factor: float) -> str:
    """The profile with its load model scaled by ``factor``: every load it estimates is
    ``factor`` times what the original estimates (1.08: a model that reads 8% high, as
    after a drift or a calibration gone wrong). a, b and the static map are all scaled."""
    import tomllib

    import msgspec

    from shared.profile import dump_profile, parse_profile
    p = parse_profile(tomllib.loads(profile_toml))
    lm = p.load_model
    model = msgspec.structs.replace(
        lm, a=lm.a * factor, b=lm.b * factor,
        calibration=tuple((q, m * factor) for q, m in lm.calibration))
    return dump_profile(msgspec.structs.replace(p, load_model=model))
