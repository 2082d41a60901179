"""Weighbridge reconciliation measured end to end, on simulated ground truth.

    python -m tools.reconcile_eval [--out DIR] [--duration SECONDS] [--bias 0.08]

Two wheel loaders of one customer load trucks at one site for a shift. Each is first
calibrated in the field (``loader-agent calibrate`` on a run of weighed buckets at the
oil temperature it works at); the second one's load model then drifts by ``--bias``
(its profile's model scaled by 1 + bias: every bucket reads that much high). Both
shifts go through real ``loader-agent replay`` processes into a real collector; the
site's weighbridge weighs every truck a drive plus some queueing after its last bucket
(the true tonnes with 1% scale noise, ``agent/simulate/tickets.py``), and its tickets
are imported with ``fleet-collector tickets import`` while the collector runs. Printed
per machine: trucks, tickets matched, the day's ratio, reconciled tonnage against the
truth, and when the flag first fired (machine_drift), and whether the targets hold:
the drifted machine flagged within the shift, its reconciled tonnage within 1.5% of
the truth, the calibrated one never flagged. Exit 1 with --check when one is missed.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo

from agent.simulate.generate import Scenario, simulate, write_log
from agent.simulate.tickets import SLACK, TRANSIT, biased_profile, true_trucks, write_tickets

CUSTOMER = "acme-quarry"
ZONE = "Europe/Stockholm"
#: the targets (issue 10, item 4)
TONNAGE_TARGET = 0.015


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(*args: str, timeout: float = 300) -> str:
    r = subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True,
                       timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(args[:2])} failed ({r.returncode}): {r.stderr[-2000:]}")
    return r.stdout


def _calibrated(out: Path, name: str, machine_seed: int, oil: float, seed: int) -> Path:
    """The machine's profile after a field calibration on a run of weighed buckets."""
    cal = simulate(Scenario(f"{name}-cal", "calibration", "gravel", "short", duration=600,
                            seed=seed, machine_seed=machine_seed, oil_temp=oil,
                            machine_id=name, rate_hz=20))
    p = write_log(cal, out / name / "calibration", "log")
    known = p["known"]            # every bucket of the run: about 12-16
    prof = out / name / "calibrated.profile.toml"
    _run("agent.cli.main", "calibrate", str(p["log"]), "--machine", str(p["profile"]),
         "--known", str(known), "--out", str(prof))
    return prof


def _shifts(out: Path, machines: dict[str, tuple[int, float]], duration: float, oil: float,
            seed: int) -> tuple[dict[str, tuple[Path, Path]], dict[str, Any]]:
    """Each machine's calibrated (then biased) profile and simulated shift log, and the
    simulator's truth."""
    logs: dict[str, tuple[Path, Path]] = {}
    truth: dict[str, Any] = {}
    for k, (name, (mseed, b)) in enumerate(machines.items()):
        prof = _calibrated(out, name, mseed, oil, seed + 10 + k)
        if b:
            prof.write_text(biased_profile(prof.read_text(), 1 + b), encoding="utf-8")
        sim = simulate(Scenario(name, ("experienced", "intermediate")[k % 2], "shot_rock",
                                "short", duration=duration, seed=seed + 20 + k,
                                machine_seed=mseed, oil_temp=oil, machine_id=name,
                                rate_hz=20))
        logs[name] = (write_log(sim, out / name / "shift", "log")["log"], prof)
        truth[name] = sim.truth
    return logs, truth


def _weighbridge(out: Path, machines: dict[str, tuple[int, float]], truth: dict[str, Any],
                 t0: float, seed: int, transit: float, slack: float,
                 name_machine: bool) -> tuple[Path, list[Any]]:
    """One weighbridge at the site: both loaders' trucks, in the order they are weighed,
    in one CSV file; the file and its tickets (weighed_at, header, ticket, machine)."""
    rows: list[Any] = []
    for k, name in enumerate(machines):
        part = out / name / "tickets.csv"
        for r in write_tickets(truth[name], part, CUSTOMER, t0, seed=seed + 30 + k,
                               transit=transit, slack=slack, prefix=f"S{k + 1}-"):
            rows.append((r["weighed_at"], part.read_text().splitlines()[0], r, name))
    site = out / "weighbridge.csv"
    with site.open("w", encoding="utf-8") as fh:
        fh.write("ticket_id,customer,weighed_at,net_t,hauler"
                 + (",machine\n" if name_machine else "\n"))
        for n, (at, _, r, name) in enumerate(sorted(rows, key=lambda x: x[0])):
            when = dt.datetime.fromtimestamp(round(at), dt.UTC).astimezone(ZoneInfo(ZONE))
            fh.write(f"W{n + 1:06d},{CUSTOMER},{when.isoformat()},{r['net_t']:.2f},"
                     f"{r['hauler']}" + (f",{name}\n" if name_machine else "\n"))
    return site, rows


def _wait_for(col: subprocess.Popen[bytes], db: Path, out: Path) -> None:
    """Until the collector announces itself (at most 30 s); RuntimeError if it does not."""
    side = Path(str(db) + ".collector.json")
    end = time.monotonic() + 30
    while not side.exists() and col.poll() is None and time.monotonic() < end:
        time.sleep(0.05)
    if not side.exists():
        raise RuntimeError(f"the collector did not start: see {out / 'collector.log'}")


def evaluate(out: Path, duration: float = 28800.0, bias: float = 0.08, seed: int = 2026,
             oil: float = 45.0, transit: float = TRANSIT, slack: float = SLACK,
             min_lag: float | None = None, name_machine: bool = False) -> dict:
    """Run the whole chain; the measured figures per machine (see the module doc)."""
    out.mkdir(parents=True, exist_ok=True)
    db = out / "fleet.duckdb"
    for f in (db, Path(str(db) + ".wal")):
        f.unlink(missing_ok=True)
    start = dt.datetime(2026, 3, 2, 6, 0, tzinfo=ZoneInfo(ZONE))   # a day shift, local
    t0 = start.timestamp()
    machines = {"L120-OK": (seed + 1, 0.0), "L120-DRIFT": (seed + 2, bias)}
    logs, truth = _shifts(out, machines, duration, oil, seed)
    site, rows = _weighbridge(out, machines, truth, t0, seed, transit, slack, name_machine)
    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    log = (out / "collector.log").open("wb")
    alog = (out / "agents.log").open("ab")
    agents: list[subprocess.Popen] = []
    col = subprocess.Popen([sys.executable, "-m", "collector.cli", "serve", "--db", str(db),
                            "--listen", ep], stdout=log, stderr=subprocess.STDOUT)
    try:
        _wait_for(col, db, out)
        agents += [subprocess.Popen(
            [sys.executable, "-m", "agent.cli.main", "replay", str(lg), "--machine", str(pf),
             "--customer", CUSTOMER, "--connect", ep, "--spool", str(out / name / "spool"),
             "--start-time", start.isoformat(), "--timeout", "240"],
            stdout=subprocess.DEVNULL, stderr=alog)
            for name, (lg, pf) in logs.items()]
        codes = [a.wait(300) for a in agents]
        if any(codes):
            raise RuntimeError(f"replay failed ({codes}): see {out / 'agents.log'}")
        for name in machines:
            _run("collector.cli", "machines", "--db", str(db), "--tz", name, ZONE)
        lag = ["--min-lag", f"{transit if min_lag is None else min_lag:g}"]
        imported = _run("collector.cli", "tickets", "import", "--db", str(db), *lag,
                        str(site)).strip()
        again = _run("collector.cli", "tickets", "import", "--db", str(db), *lag,
                     str(site)).strip()

        def q(sql: str) -> list[dict]:
            o = _run("collector.cli", "sql", "--db", str(db), "--json", sql)
            return [json.loads(x) for x in o.splitlines()]
        rec = {r["machine_id"]: r for r in q("SELECT * FROM machine_reconciliation")}
        drift = q("SELECT machine_id, min(weighed_at) FILTER (flag) AS first_flag, "
                  "count(*) FILTER (flag) AS flagged, count(*) AS points FROM machine_drift "
                  "GROUP BY 1")
        status = {(r["status"]): r["n"] for r in q(
            "SELECT status, count(*) AS n FROM ticket_matches GROUP BY 1")}
        unmatched = q("SELECT machine_id, count(*) AS n FROM unmatched_trucks GROUP BY 1")
        right = q("SELECT machine_id, ticket_id, last_at FROM ticket_matches WHERE "
                  "status = 'matched'")
    finally:
        for a in agents:
            if a.poll() is None:
                os.kill(a.pid, signal.SIGKILL)
                a.wait(10)
        if col.poll() is None:
            os.kill(col.pid, signal.SIGTERM)
            try:
                col.wait(30)
            except subprocess.TimeoutExpired:
                os.kill(col.pid, signal.SIGKILL)
        log.close()
        alog.close()
    # which matches are right: the ticket's own truck (by its true last bucket)
    own = {}
    for n, (_, _, r, name) in enumerate(sorted(rows, key=lambda x: x[0])):
        own[f"W{n + 1:06d}"] = (name, r["last"])
    correct = sum(1 for m in right if own[m["ticket_id"]][0] == m["machine_id"] and abs(
        dt.datetime.fromisoformat(m["last_at"]).timestamp() - own[m["ticket_id"]][1]) < 10)
    res: dict[str, Any] = {"imported": imported, "again": again, "status": status,
           "matched_right": correct, "matched": len(right), "machines": {}}
    dr = {d["machine_id"]: d for d in drift}
    um = {u["machine_id"]: u["n"] for u in unmatched}
    for name, (_, b) in machines.items():
        r = rec[name]
        true_t = sum(t["tonnes"] for t in true_trucks(truth[name]))
        d = dr.get(name, {})
        first = d.get("first_flag")
        res["machines"][name] = {
            "bias": b, "trucks_true": len(true_trucks(truth[name])), "trucks": r["trucks"],
            "matched": r["matched"], "outliers": r["outliers"],
            "unmatched_trucks": um.get(name, 0), "ratio": r["ratio"],
            "estimated_t": r["estimated_t"], "reconciled_t": r["reconciled_t"],
            "true_t": true_t, "estimate_err": r["estimated_t"] / true_t - 1,
            "reconciled_err": r["reconciled_t"] / true_t - 1 if r["reconciled_t"] else None,
            "day_flag": r["flag"], "drift_flagged_points": d.get("flagged", 0),
            "drift_points": d.get("points", 0),
            "first_flag_h": None if first is None else
            (dt.datetime.fromisoformat(first).timestamp() - t0) / 3600}
    return res


def targets(res: dict) -> dict[str, bool]:
    ok, drifted = res["machines"]["L120-OK"], res["machines"]["L120-DRIFT"]
    return {
        "drifted machine flagged within the shift": bool(
            drifted["day_flag"] and drifted["first_flag_h"] is not None),
        f"its reconciled tonnage within {TONNAGE_TARGET:.1%}": (
            drifted["reconciled_err"] is not None
            and abs(drifted["reconciled_err"]) <= TONNAGE_TARGET),
        "calibrated machine never flagged": not ok["day_flag"]
        and ok["drift_flagged_points"] == 0,
    }


def report(res: dict) -> str:
    out = [res["imported"], f"again: {res['again']}",
           f"tickets: {res['status']}; matched to their own truck: {res['matched_right']} of "
           f"{res['matched']}", "",
           f"{'machine':<11} {'bias':>5} {'trucks':>10} {'matched':>7} {'outl':>4} "
           f"{'unm':>4} {'ratio':>6} {'est err':>8} {'recon err':>9} {'flag':>5} "
           f"{'first flag':>10}"]
    for name, m in res["machines"].items():
        first = "-" if m["first_flag_h"] is None else f"{m['first_flag_h']:.1f} h"
        out.append(f"{name:<11} {m['bias']:>+5.0%} {m['trucks']:>4} ({m['trucks_true']:>3}) "
                   f"{m['matched']:>7} {m['outliers']:>4} {m['unmatched_trucks']:>4} "
                   f"{m['ratio']:>6.3f} {m['estimate_err']:>+8.1%} "
                   f"{m['reconciled_err']:>+9.2%} {str(m['day_flag']):>5} {first:>10}")
    out.append("")
    for what, ok in targets(res).items():
        out.append(f"{'met   ' if ok else 'MISSED'} {what}")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.reconcile_eval", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="reconcile", help="working directory")
    ap.add_argument("--duration", type=float, default=28800.0,
                    help="seconds of the shift (default: 8 h)")
    ap.add_argument("--bias", type=float, default=0.08, help="the drifted model's error")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--slack", type=float, default=SLACK,
                    help=f"s of queueing at the scale at most (default: {SLACK:g})")
    ap.add_argument("--min-lag", type=float,
                    help=f"tickets import --min-lag (default: the drive, {TRANSIT:g} s)")
    ap.add_argument("--name-machine", action="store_true",
                    help="the scale records the loader: tickets carry a machine column")
    ap.add_argument("--check", action="store_true", help="exit 1 if a target is missed")
    args = ap.parse_args(argv)
    res = evaluate(Path(args.out), args.duration, args.bias, args.seed, slack=args.slack,
                   min_lag=args.min_lag, name_machine=args.name_machine)
    print(report(res))
    return 1 if args.check and not all(targets(res).values()) else 0


if __name__ == "__main__":
    sys.exit(main())
