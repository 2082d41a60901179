"""``loader-agent replay LOG``: identify a log as on board, spool, send until acknowledged."""

from __future__ import annotations

import argparse
import hashlib
import logging
import math
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path

from agent import __version__
from agent.cli.common import Progress
from agent.cycles.patterns import load_patterns
from agent.identifier import Cycle, Identifier
from agent.operating import OperatingMeter
from agent.spool import Spool
from agent.uplink import Uplink
from shared import wire
from shared.errors import UsageError
from shared.ids import ID_RULE, check_id
from shared.profile import load_profile
from shared.signals import EPOCH_THRESHOLD

HELP = "identify a log as the on-board agent would and deliver it to a collector"
DESCRIPTION = """\
Identify LOG in bounded memory as the on-board agent does, keep every cycle summary
in the durable spool DIR, send the summaries to the collector at ENDPOINT and exit 0
once the collector has acknowledged all of them as committed. The collector may be
down at the start or restart meanwhile: the replay waits and resends. Replaying the
same log again (same spool) gives its cycles the same sequence numbers: no new rows.
The log's operating hours (per UTC hour: time logged, engine running, fuel) go along,
keyed by the log's content, so they too are stored once.

example:
  loader-agent replay shift.csv --machine m.toml --customer acme \\
      --connect tcp/127.0.0.1:7447 --spool /var/lib/loader-agent/spool

A new spool first asks the collector where the machine's sequence stands and
numbers after it, so a replaced spool never reuses a number the collector holds.
Acknowledged summaries stay in the spool for --retain-days: a collector that lost
them (restored from a backup, WAL cut short) gets them again at the next hello. A
summary that cannot be read back or that the collector refuses for good (implausible,
or its number holds another cycle there) is quarantined in the spool with its reason
and never blocks the others.

exit status: 0 all acknowledged; 2 bad input; 4 --timeout ran out (the unsent
summaries stay in the spool for the next run); 5 all delivered but some summaries
were quarantined (listed on stderr); 130 interrupted.
"""

log = logging.getLogger("agent.replay")
EXIT_TIMEOUT = 4
EXIT_QUARANTINED = 5
#: s between two "waiting for the collector" lines
WAIT_NOTICE = 30.0


def add_parser(sub) -> None:
    p = sub.add_parser("replay", help=HELP, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", help="sensor log, .csv or .parquet")
    add_fleet_options(p)
    p.add_argument("--start-time", help="ISO 8601 time of t = 0 for a log with relative time "
                                        "(default: when the replay first ran)")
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


def log_key(path: Path) -> str:
    """Content hash: the same log gets the same sequence numbers wherever it lies."""
    h = hashlib.blake2b(digest_size=16)
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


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


def to_summary(c: Cycle, seq: int, offset: float) -> wire.CycleSummary:
    return wire.CycleSummary(seq=seq, kind=c.kind, start=c.start + offset, end=c.end + offset,
                             events=c.events, distance=c.distance, load=c.load, fuel=c.fuel,
                             edits=c.edits, operator=c.operator, load_sd=c.load_sd)


def store(spool: Spool, cycles: list[Cycle], first: int, offset: float) -> None:
    """Put cycles into the spool as summaries numbered first, first + 1, ..."""
    if cycles:
        spool.put([(first + i, wire.encode(to_summary(c, first + i, offset)))
                   for i, c in enumerate(cycles)])


@contextmanager
def delivering(args: argparse.Namespace, profile):
    """The spool, a running uplink to the collector, and an event set by SIGINT/SIGTERM;
    all torn down (signals restored) on exit."""
    spool = Spool(args.spool, profile.id, args.customer, retain_days=args.retain_days,
                  retain_max=args.retain_max)
    tls = None
    if args.tls_dir:
        base = Path(args.tls_dir)
        key = getattr(args, "tls_key", None) or \
            base / "machines" / args.customer / f"{profile.id}.key"
        tls = (str(base / "ca.pem"),
               str(base / "machines" / args.customer / f"{profile.id}.pem"), str(key))
        for f in tls:
            if not Path(f).exists():
                raise ValueError(f"{f}: missing (issue it with `fleet-collector pki issue`; "
                                 "a revoked machine has none)")
            if not os.access(f, os.R_OK):
                raise ValueError(f"{f}: not readable by this user (uid {os.getuid()}); "
                                 "under systemd hand the key over with LoadCredential= "
                                 "and --tls-key %d/machine.key (deploy/loader-agent.service)")
    uplink = Uplink(spool, args.connect, hello_for(profile, args.customer), batch=args.batch,
                    config_file=args.config, tls=tls)
    stop = threading.Event()
    old = {s: signal.signal(s, lambda signum, frame: stop.set())
           for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        uplink.start()
        uplink.ready.wait()
        if uplink.error is not None:
            raise ValueError(f"cannot open the fleet link: {uplink.error}")
        yield spool, uplink, stop
    finally:
        uplink.stop()
        if uplink.is_alive():
            uplink.join(timeout=10)
        spool.close()
        for s, h in old.items():
            signal.signal(s, h)


def register(spool: Spool, key: str, samples, start_time: float) -> tuple[int, float]:
    """(first seq, start time) of a recorded log in the spool, the same whenever it is
    replayed (or run --realtime) again. A log in epoch time numbers its cycles from its
    own start (in 0.1 s), whatever the spool: a cycle lasts more than 0.1 s, so logs of
    one machine cannot overlap."""
    t0 = float(samples.t[0])
    own = int(math.floor(t0 * 10)) if t0 > EPOCH_THRESHOLD else None
    return spool.register_log(key, start_time, len(samples) + 1, own)


def wait_synced(uplink: Uplink, spool: Spool, stop: threading.Event, connect: list[str],
                deadline: float | None = None) -> bool:
    """Before numbering anything, a spool that never met a collector learns where the
    machine's sequence stands there. Says so once, then every WAIT_NOTICE s. False when
    stopped or past ``deadline`` (time.monotonic)."""
    if spool.synced():
        return True
    where = ", ".join(connect)
    log.warning("new spool %s: waiting for the collector at %s to learn where this "
                "machine's sequence stands", spool.dir, where)
    notice = time.monotonic() + WAIT_NOTICE
    while not uplink.synced.wait(0.05):
        if stop.is_set() or (deadline is not None and time.monotonic() > deadline):
            return False
        if time.monotonic() >= notice:
            notice += WAIT_NOTICE
            log.warning("still waiting for the collector at %s", where)
    return True


def report_quarantine(spool: Spool, before: int) -> int:
    """Name the summaries quarantined since ``before`` on stderr; how many there were."""
    new = spool.quarantined()[before:]
    if new:
        shown = "; ".join(f"seq {q}: {why}" for q, why in new[:5])
        more = f" (and {len(new) - 5} more)" if len(new) > 5 else ""
        print(f"error: {len(new)} summaries could not be delivered and are quarantined in "
              f"the spool {spool.dir}: {shown}{more}", file=sys.stderr)
    return len(new)


def check_fleet_ids(args: argparse.Namespace, profile) -> None:
    """--customer and the profile's machine id are ids (shared/ids.py) and the hello is one
    the collector accepts (max_load, model), or UsageError."""
    check_id(args.customer, "--customer")
    check_id(profile.id, f"{args.machine}: machine.id")
    why = wire.check_hello(hello_for(profile, args.customer))
    if why is not None:          # the collector would refuse this machine's hello
        raise UsageError(f"{args.machine}: {why}")


def hello_for(profile, customer: str) -> wire.Hello:
    return wire.Hello(wire.SCHEMA_VERSION, customer, profile.id, profile.model,
                      profile.max_load, f"loader-agent {__version__}")


def run(args: argparse.Namespace) -> int:
    profile = load_profile(args.machine)
    patterns = load_patterns(args.patterns)
    check_fleet_ids(args, profile)
    from agent.cli.identify import load_samples
    path = Path(args.log)
    samples = load_samples(args)
    key = log_key(path)
    with delivering(args, profile) as (spool, uplink, stop):
        deadline = None if args.timeout is None else time.monotonic() + args.timeout
        quarantined = len(spool.quarantined())
        if not wait_synced(uplink, spool, stop, args.connect, deadline):
            if stop.is_set():
                return 130
            print(f"error: timed out after {args.timeout:g} s: the collector at "
                  f"{', '.join(args.connect)} did not answer; nothing was identified or "
                  "spooled", file=sys.stderr)
            return EXIT_TIMEOUT
        first, start_time = register(spool, key, samples, parse_time(args.start_time))
        if args.start_time and abs(parse_time(args.start_time) - start_time) > 1e-6:
            log.warning("this log was first replayed with start time %s; keeping it so its "
                        "cycles keep their identity",
                        datetime.fromtimestamp(start_time, UTC))
        offset = 0.0 if samples.t[0] > EPOCH_THRESHOLD else start_time
        ident = Identifier(profile, patterns)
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
                return 130
        cycles = ident.flush()
        store(spool, cycles, first + n, offset)
        n += len(cycles)
        spool.finish_log(key, n)
        hours = meter.report()
        spool.put_operating(f"log:{key}", hours)   # the log's own: a replay replaces them
        uplink.wake()
        prog.close()
        log.info("identified %d cycles and %d operating hours in %s; %d cycles to deliver",
                 n, len(hours), path, spool.pending_count())
        notice = time.monotonic() + WAIT_NOTICE
        # done when all is acknowledged, and the collector was asked (at the hello) what
        # it lacks of what this spool delivered before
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
        if report_quarantine(spool, quarantined):
            return EXIT_QUARANTINED
        log.info("all %d summaries acknowledged", n)
        return 0
