"""``loader-agent run``: the live on-board mode. Source -> identifier -> spool -> collector,
plus live status for on-board control at every decided event, until stopped."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from agent.cli.common import check_number
from agent.cli.replay import add_fleet_options, check_fleet_numbers, fleet_settings, parse_time
from agent.cycles.patterns import load_patterns
from agent.delivery.service import (
    check_fleet_ids,
    delivering,
    log_key,
    register,
    store,
    wait_synced,
)
from agent.delivery.spool import Spool
from agent.delivery.uplink import Uplink
from agent.events.detector import Event
from agent.identifier import Identifier
from agent.operating import OperatingMeter
from agent.ring import SignalRing
from agent.source.live import RealtimeLog, Source, StdinCsv
from shared import wire
from shared.profile import load_profile
from shared.signals import EPOCH_THRESHOLD, Samples

#: s of wall time between operating-hour reports to the spool (the hour so far)
OPERATING_REPORT = 60.0

HELP = "live on-board mode: identify a live source, deliver, publish live status"
DESCRIPTION = """\
Run the agent on a live source until stopped (SIGTERM/SIGINT) or until the source
ends. Every identified cycle is stored in the spool with the machine's next
sequence number (continuing across restarts) and delivered to the collector; at
every decided event the current automaton states are published on
fleet/<customer>/<machine>/status for on-board control. Operating hours (per UTC
hour: time with samples, engine running, fuel) are spooled every minute and sent
with the summaries.

sources:
  --realtime LOG     a recorded log at its own pace (--speed N: N times faster)
  --stdin            CSV sample lines on stdin (header first), as they arrive
  --can CHANNEL      a live CAN bus (J1939 + DBC: --dbc, --can-map)

example:
  loader-agent run --realtime shift.csv --machine m.toml --customer acme \\
      --connect tcp/127.0.0.1:7447 --spool /var/lib/loader-agent/spool
"""

log = logging.getLogger("agent.run")


def add_parser(sub) -> None:
    p = sub.add_parser("run", help=HELP, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--realtime", metavar="LOG", help="replay a log at real-time pace")
    src.add_argument("--stdin", action="store_true", help="read CSV samples from stdin")
    src.add_argument("--can", metavar="CHANNEL", help="a live CAN bus (e.g. can0), decoded "
                                                     "with --dbc and --can-map")
    p.add_argument("--can-interface", default="socketcan",
                   help="python-can interface of --can (default: socketcan)")
    p.add_argument("--dbc", metavar="FILE", help="with --can: the bus DBC")
    p.add_argument("--can-map", metavar="FILE", help="with --can: signal mapping TOML")
    p.add_argument("--speed", type=float, default=1.0, help="with --realtime: pace factor")
    p.add_argument("--start-time", help="ISO 8601 time of t = 0 for relative time "
                                        "(default: now)")
    p.add_argument("--cycle-ring", type=float, default=600.0, metavar="SECONDS",
                   help="raw signals kept on board for fetch-cycle (default: 600)")
    p.add_argument("--drain", type=float, default=10.0, metavar="SECONDS",
                   help="on stop, keep delivering for up to this long (default: 10)")
    add_fleet_options(p)
    p.set_defaults(run=run)


def status_of(ident: Identifier, machine: str, offset: float) -> wire.Status:
    s = ident.live_state()

    def ab(x: float | None) -> float | None:
        return None if x is None else x + offset
    return wire.Status(wire.SCHEMA_VERSION, machine, s.t + offset, s.last_event,
                       ab(s.last_event_t), ab(s.in_cycle_since),
                       [(x["kind"], x["state"], x["progress"]) for x in s.states])


def open_source(args: argparse.Namespace, start: float | None) -> Source:
    """The live source the options name: a CAN bus, a log at its pace, or stdin."""
    if args.can:
        if not (args.dbc and args.can_map):
            raise ValueError("--can needs --dbc and --can-map")
        from agent.source.can import CanBusSource, CanMapping
        return CanBusSource(CanMapping.load(args.dbc, args.can_map), args.can,
                            args.can_interface)
    if args.realtime:
        return RealtimeLog(args.realtime, args.speed, start_time=start)
    return StdinCsv(sys.stdin, start_time=start)


class LiveRun:
    """One run's flow from the source's chunks into the spool: numbering, the ring of
    raw signals, operating hours every OPERATING_REPORT s and live status at every
    decided event. ``log_first``: the first number of a recorded log's cycles (the same
    at every restart), else None (the spool's next)."""

    def __init__(self, ident: Identifier, machine: str, spool: Spool, uplink: Uplink,
                 ring: SignalRing, run_id: str, log_first: int | None) -> None:
        self.ident, self.machine = ident, machine
        self.spool, self.uplink, self.ring = spool, uplink, ring
        self.run_id, self.log_first = run_id, log_first
        self.meter = OperatingMeter()
        self.next_report = time.monotonic() + OPERATING_REPORT
        self.last_event: Event | None = None
        self.n = 0

    def number(self, k: int) -> int:
        """The first of the next k cycles' numbers: the log's, or the spool's next."""
        return self.spool.allocate(k) if self.log_first is None else self.log_first + self.n

    def take(self, chunk: Samples, offset: float) -> None:
        self.ring.add(chunk, offset)
        cycles = self.ident.update(chunk)
        self.meter.update(chunk.t + offset, chunk.fuel_rate)
        if time.monotonic() >= self.next_report:
            self.next_report = time.monotonic() + OPERATING_REPORT
            self.spool.put_operating(self.run_id, self.meter.report())
            self.uplink.wake()
        if cycles:
            first = self.number(len(cycles))
            for i, c in enumerate(cycles):
                self.ring.cycle(first + i, c.start + offset, c.end + offset)
            store(self.spool, cycles, first, offset)
            self.n += len(cycles)
            self.uplink.wake()
        ev = self.ident.last_event()
        if ev is not None and ev is not self.last_event:   # a new event was decided
            self.last_event = ev
            self.uplink.open_link.publish_status(status_of(self.ident, self.machine, offset))

    def finish(self, offset: float) -> None:
        """The cycles the end of the stream decides."""
        cycles = self.ident.flush()
        if cycles:
            store(self.spool, cycles, self.number(len(cycles)), offset)
            self.n += len(cycles)

    def report_operating(self) -> None:
        """The operating hours so far, to the spool and on to the collector."""
        self.spool.put_operating(self.run_id, self.meter.report())
        self.uplink.wake()


def run(args: argparse.Namespace) -> int:
    check_fleet_numbers(args)
    check_number("--speed", args.speed, 0, 10_000, above=True)
    check_number("--cycle-ring", args.cycle_ring, 0, 86_400, above=True)
    check_number("--drain", args.drain, 0, 3600)
    profile = load_profile(args.machine)
    patterns = load_patterns(args.patterns)
    check_fleet_ids(args.customer, profile, args.machine)
    start = parse_time(args.start_time) if args.start_time else None
    source = open_source(args, start)
    key, relative = None, False
    if isinstance(source, RealtimeLog):
        key = log_key(Path(args.realtime))
        relative = float(source.samples.t[0]) <= EPOCH_THRESHOLD
    proposed = start or time.time()
    with delivering(fleet_settings(args), profile,
                    [(key, proposed)] if key and relative else None) as (spool, uplink, stop):
        if not wait_synced(uplink, spool, stop, args.connect,
                           log_key=key if relative else None):
            return 0
        log_first = None      # a recorded log keeps its numbers and start across restarts
        if isinstance(source, RealtimeLog):
            assert key is not None
            log_first, start_time = register(spool, key, source.samples, proposed,
                                             uplink.known_logs, start)
            # t = 0 at the start time, as replay places it (the same registration)
            source.offset = start_time if relative else 0.0
        ring = SignalRing(args.cycle_ring)
        uplink.open_link.serve_cycles(ring)
        # this run's operating hours (a recorded log's: the same source at every restart)
        run_id = f"log:{key}" if key is not None else f"run:{time.time():.3f}"
        live = LiveRun(Identifier(profile, patterns), profile.id, spool, uplink, ring, run_id,
                       log_first)
        log.info("running on %s", args.can or args.realtime or "stdin")
        for chunk in source.chunks():
            live.take(chunk, source.offset)
            if stop.is_set():
                break
        live.finish(source.offset)
        if key is not None and not stop.is_set():
            spool.finish_log(key, live.n)
        live.report_operating()
        end = time.monotonic() + args.drain
        while (spool.pending_count() or spool.pending_operating(1)
               or not uplink.synced.is_set()) and time.monotonic() < end:
            time.sleep(0.05)
        log.info("stopped after %d cycles; %d wait in the spool", live.n, spool.pending_count())
        return 0
