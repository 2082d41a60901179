"""``loader-agent replay LOG``: identify a log as on board, spool, send until acknowledged."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

from agent.cli.common import Progress, check_number
from agent.cycles.patterns import load_patterns
from agent.delivery.service import (
    WAIT_NOTICE,
    FleetSettings,
    check_fleet_ids,
    delivering,
    log_key,
    register,
    report_quarantine,
    store,
    wait_synced,
)
from agent.delivery.spool import Spool
from agent.delivery.uplink import Uplink
from agent.identifier import Identifier
from agent.operating import OperatingMeter
from shared import wire
from shared.errors import UsageError
from shared.ids import ID_RULE
from shared.profile import load_profile
from shared.signals import EPOCH_THRESHOLD, Samples

HELP = "identify a log as the on-board agent would and deliver it to a collector"
DESCRIPTION = """\
Identify LOG in bounded memory as the on-board agent does, keep every cycle summary
in the durable spool DIR, send the summaries to the collector at ENDPOINT and exit 0
once the collector has acknowledged all of them as committed (saying so in one line).
The collector may be
down at the start or restart meanwhile: the replay waits and resends. Replaying the
same log again (same spool) gives its cycles the same sequence numbers: no new rows.
The log's operating hours (per UTC hour: time logged, engine running, fuel) go along,
keyed by the log's content, so they too are stored once. A log in relative time starts
at the moment it is first replayed (one longer than a day ends then instead, so that
none of it lies more than a day ahead), unless --start-time places it.

example:
  loader-agent replay shift.csv --machine m.toml --customer acme \\
      --connect tcp/127.0.0.1:7447 --spool /var/lib/loader-agent/spool

A new spool first asks the collector where the machine's sequence stands and
numbers after it, so a replaced spool never reuses a number the collector holds.
Acknowledged summaries stay in the spool for --retain-days: a collector that lost
them (restored from a backup, WAL cut short) gets them again at the next hello. A
summary that cannot be read back or that the collector refuses for good (implausible,
or its number holds another cycle there) is quarantined in the spool with its reason
and never blocks the others (`loader-agent quarantine` lists them and puts them back).

exit status: 0 all acknowledged; 2 bad input; 4 --timeout ran out (the unsent
summaries stay in the spool for the next run); 5 all delivered but some summaries
were quarantined (listed on stderr); 130 interrupted.
"""

log = logging.getLogger("agent.replay")
EXIT_TIMEOUT = 4
EXIT_QUARANTINED = 5


def add_parser(sub) -> None:
    p = sub.add_parser("replay", help=HELP, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", help="sensor log, .csv or .parquet")
    add_fleet_options(p)
    p.add_argument("--start-time", help="ISO 8601 time of t = 0 for a log with relative time "
                                        "(default: the moment the replay first ran; a log "
                                        "longer than a day ends then; one the collector has from "
                                        "another spool keeps its start)")
    from agent.cli.identify import add_can_options
    add_can_options(p)
    p.add_argument("--timeout", type=float, default=None, metavar="SECONDS",
                   help="give up after this long without full acknowledgement (exit 4)")
    p.set_defaults(run=run)


def add_fleet_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``replay`` and ``run``."""
    p.add_argument("--machine", required=True, metavar="PROFILE", help="machine profile TOML")
    p.add_argument("--customer", required=True, metavar="ID",
                   help=f"customer operating it; an id, as the profile's machine.id: {ID_RULE}")
    p.add_argument("-e", "--connect", required=True, action="append", metavar="ENDPOINT",
                   help="collector endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--spool", required=True, metavar="DIR", help="durable spool directory")
    p.add_argument("--patterns", metavar="FILE", help="cycle pattern file, or 'paper'")
    p.add_argument("--batch", type=int, default=500, help="summaries per message")
    p.add_argument("-c", "--config", metavar="FILE",
                   help="Zenoh configuration (JSON5, e.g. deploy/zenoh-agent.json5); "
                        "--connect and disabled discovery override it")
    p.add_argument("--tls-dir", metavar="PKI",
                   help="mutual TLS: PKI/ca.pem and this machine's certificate "
                        "PKI/machines/<customer>/<machine>.pem and .key")
    p.add_argument("--tls-key", metavar="FILE",
                   help="with --tls-dir: this machine's private key from FILE instead "
                        "(under systemd, LoadCredential= hands it over as %%d/machine.key)")
    p.add_argument("--retain-days", type=float, default=7.0, metavar="DAYS",
                   help="keep acknowledged summaries this long, to send again to a "
                        "collector that lost them (default: 7)")
    p.add_argument("--retain-max", type=int, default=200_000, metavar="N",
                   help="and at most this many of them, the newest (default: 200000, "
                        "about 20 MB)")


def parse_time(text: str | None) -> float:
    if text is None:
        return time.time()
    try:
        dt = datetime.fromisoformat(text)
    except ValueError:
        raise ValueError(f"--start-time {text!r} is not ISO 8601 "
                         "(e.g. 2026-12-14T06:00:00Z)") from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    return dt.timestamp()


#: s: how far ahead of its clock the collector takes a summary (shared/wire.py)
AHEAD_MAX = 86400.0


def placed_start(samples: Samples, text: str | None, now: float) -> float:
    """The time of t = 0 for a log in relative time: ``--start-time`` (``text``), or
    without it ``now``, the moment of the replay (the log contract's default). A log
    too long for that, whose tail would lie more than AHEAD_MAX ahead, where the
    collector refuses cycles, ends at ``now`` instead, so none of it is quarantined.
    UsageError when --start-time places a sample before 2000-01-01 or past now + 1 day,
    the times a summary may have."""
    last = float(samples.t[-1])
    if text is None:
        return now if last < AHEAD_MAX else now - last
    start = parse_time(text)
    first_at, last_at = start + float(samples.t[0]), start + last
    if first_at < wire.EPOCH_MIN or last_at > now + 86400.0:
        raise UsageError(
            f"--start-time {text}: places the log at {_iso(first_at)} .. {_iso(last_at)}, "
            "outside 2000-01-01 .. now + 1 day, where the collector refuses cycles "
            "(without --start-time it starts now, or ends now if longer than a day)")
    return start


def warn_future_tail(samples: Samples, start: float, now: float) -> None:
    """One line when the start this log keeps (first replayed with it, before a replay
    without --start-time ended the log at its moment) puts samples past now + 1 day."""
    if start + float(samples.t[-1]) > now + 86400.0:
        log.warning("this log keeps the start time %s it was first replayed with: its "
                    "cycles after %s lie more than a day ahead and the collector refuses "
                    "them; they wait in the spool's quarantine (`loader-agent quarantine "
                    "--release` once their time has come)", _iso(start),
                    _iso(now + 86400.0))


def _iso(t: float) -> str:
    try:
        return datetime.fromtimestamp(t, UTC).isoformat(timespec="seconds")
    except (OverflowError, OSError, ValueError):
        return f"{t:g} s"


def check_fleet_numbers(args: argparse.Namespace) -> None:
    """The numbers of add_fleet_options within reason, before any work."""
    check_number("--batch", args.batch, 1, 10_000)
    check_number("--retain-days", args.retain_days, 0, 3650)
    check_number("--retain-max", args.retain_max, 0, 100_000_000)


def fleet_settings(args: argparse.Namespace) -> FleetSettings:
    """The fleet options (add_fleet_options) as delivery settings."""
    return FleetSettings(customer=args.customer, connect=args.connect, spool=args.spool,
                         batch=args.batch, config=args.config, tls_dir=args.tls_dir,
                         tls_key=getattr(args, "tls_key", None),
                         retain_days=args.retain_days, retain_max=args.retain_max)


def run(args: argparse.Namespace) -> int:
    check_fleet_numbers(args)
    if args.timeout is not None:
        check_number("--timeout", args.timeout, 0, 1e7, above=True)
    profile = load_profile(args.machine)
    patterns = load_patterns(args.patterns)
    check_fleet_ids(args.customer, profile, args.machine)
    from agent.cli.identify import load_samples
    path = Path(args.log)
    samples = load_samples(args)
    key = log_key(path)
    relative = float(samples.t[0]) <= EPOCH_THRESHOLD
    now = time.time()
    proposed = placed_start(samples, args.start_time, now) if relative else now
    with delivering(fleet_settings(args), profile,
                    [(key, proposed)] if relative else None) as (spool, uplink, stop):
        deadline = None if args.timeout is None else time.monotonic() + args.timeout
        quarantined = len(spool.quarantined())
        if not wait_synced(uplink, spool, stop, args.connect, deadline,
                           key if relative else None):
            if stop.is_set():
                return 130
            why = ("did not answer" if uplink.implausible_max is None else
                   f"answered only with the implausible highest number "
                   f"{uplink.implausible_max}")
            print(f"error: timed out after {args.timeout:g} s: the collector at "
                  f"{', '.join(args.connect)} {why}; nothing was identified or "
                  "spooled", file=sys.stderr)
            return EXIT_TIMEOUT
        first, start_time = register(spool, key, samples, proposed, uplink.known_logs,
                                     proposed if args.start_time else None)
        offset = start_time if relative else 0.0
        if relative:
            warn_future_tail(samples, start_time, time.time())
        spooled = spool_log(samples, Identifier(profile, patterns), spool, uplink, stop,
                            first, offset, key)
        if spooled is None:
            return 130
        n, hours = spooled
        log.info("identified %d cycles and %d operating hours in %s; %d cycles to deliver",
                 n, hours, path, spool.pending_count())
        status = await_acknowledged(args, spool, uplink, stop, deadline, n)
        if status is not None:
            return status
        if report_quarantine(spool, quarantined):
            return EXIT_QUARANTINED
        log.info("all %d summaries acknowledged", n)
        print(f"{path}: {n} cycle{'s' if n != 1 else ''} and {hours} operating "
              f"hour{'s' if hours != 1 else ''} acknowledged by the collector at "
              f"{', '.join(args.connect)}")
        return 0


def spool_log(samples: Samples, ident: Identifier, spool: Spool, uplink: Uplink,
              stop: threading.Event, first: int, offset: float,
              key: str) -> tuple[int, int] | None:
    """Identify ``samples`` chunk by chunk into the spool, numbering from ``first``, and
    spool the log's operating hours; (cycles, operating hours), or None when stopped."""
    meter = OperatingMeter()
    n = 0
    prog = Progress(len(samples), "replay")
    done = 0
    for part in samples.chunks(1 << 15):
        cycles = ident.update(part)
        meter.update(part.t + offset, part.fuel_rate)
        done += len(part)
        store(spool, cycles, first + n, offset)
        n += len(cycles)
        if cycles:
            uplink.wake()
        prog.update(done)
        if stop.is_set():
            return None
    cycles = ident.flush()
    store(spool, cycles, first + n, offset)
    n += len(cycles)
    spool.finish_log(key, n)
    hours = meter.report()
    spool.put_operating(f"log:{key}", hours)   # the log's own: a replay replaces them
    uplink.wake()
    prog.close()
    return n, len(hours)


def await_acknowledged(args: argparse.Namespace, spool: Spool, uplink: Uplink,
                       stop: threading.Event, deadline: float | None, n: int) -> int | None:
    """Wait until the collector has acknowledged everything and was asked (at the hello)
    what it lacks of what this spool delivered before: None then, else the exit status
    (130 stopped, EXIT_TIMEOUT past ``deadline``)."""
    notice = time.monotonic() + WAIT_NOTICE
    while spool.pending_count() or spool.pending_operating(1) or not uplink.synced.is_set():
        if stop.is_set():
            return 130
        if time.monotonic() >= notice:
            notice += WAIT_NOTICE
            log.warning("waiting for the collector at %s: %d summaries spooled",
                        ", ".join(args.connect), spool.pending_count())
        if deadline is not None and time.monotonic() > deadline:
            print(f"error: timed out after {args.timeout:g} s: the collector at "
                  f"{', '.join(args.connect)} did not acknowledge "
                  f"{spool.pending_count()} of {n} summaries (or the operating hours); "
                  "they stay in the spool "
                  f"{args.spool} for the next run", file=sys.stderr)
            return EXIT_TIMEOUT
        time.sleep(0.05)
    return None
