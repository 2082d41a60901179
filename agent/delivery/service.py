"""What ``replay`` and ``run`` share to deliver: a log's identity in the spool, cycles
into the spool as summaries, and the spool with a running uplink to the collector.

The commands keep their argument handling and flow (agent/cli/replay.py, run.py); the
delivery itself (docs/fleet.md) lives here.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType

import msgspec

from agent import __version__
from agent.delivery.spool import Spool
from agent.delivery.uplink import Uplink
from agent.identifier import Cycle
from shared import wire
from shared.errors import UsageError
from shared.ids import check_id
from shared.profile import MachineProfile
from shared.signals import EPOCH_THRESHOLD, Samples

__all__ = ["FleetSettings", "to_summary", "store", "delivering", "register", "wait_synced",
           "report_quarantine", "check_fleet_ids", "hello_for", "log_key", "WAIT_NOTICE"]

log = logging.getLogger("agent.replay")
#: s a spool that met a collector waits to hear whether it knows a new log
ASK_WAIT = 10.0
#: s between two "waiting for the collector" lines
WAIT_NOTICE = 30.0


@dataclass(frozen=True, slots=True)
class FleetSettings:
    """Where and how to deliver: the fleet options of ``replay`` and ``run``."""

    customer: str
    connect: list[str]
    spool: str
    batch: int = 500
    config: str | None = None
    tls_dir: str | None = None
    tls_key: str | None = None
    retain_days: float = 7.0
    retain_max: int = 200_000


def log_key(path: Path) -> str:
    """Content hash: the same log gets the same sequence numbers wherever it lies."""
    h = hashlib.blake2b(digest_size=16)
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def to_summary(c: Cycle, seq: int, offset: float) -> wire.CycleSummary:
    return wire.CycleSummary(seq=seq, kind=c.kind, start=c.start + offset, end=c.end + offset,
                             events=c.events, distance=c.distance, load=c.load, fuel=c.fuel,
                             edits=c.edits, operator=c.operator, load_sd=c.load_sd)


def store(spool: Spool, cycles: list[Cycle], first: int, offset: float) -> None:
    """Put cycles into the spool as summaries numbered first, first + 1, ..."""
    if cycles:
        spool.put([(first + i, wire.encode(to_summary(c, first + i, offset)))
                   for i, c in enumerate(cycles)])


def tls_files(fleet: FleetSettings, machine: str) -> tuple[str, str, str] | None:
    """(CA, certificate, key) of mutual TLS under ``fleet.tls_dir``, each checked to be
    there and readable; None without --tls-dir."""
    if not fleet.tls_dir:
        return None
    base = Path(fleet.tls_dir)
    key = fleet.tls_key or base / "machines" / fleet.customer / f"{machine}.key"
    tls = (str(base / "ca.pem"),
           str(base / "machines" / fleet.customer / f"{machine}.pem"), str(key))
    for f in tls:
        if not Path(f).exists():
            raise ValueError(f"{f}: missing (issue it with `fleet-collector pki issue`; "
                             "a revoked machine has none)")
        if not os.access(f, os.R_OK):
            raise ValueError(f"{f}: not readable by this user (uid {os.getuid()}); "
                             "under systemd hand the key over with LoadCredential= "
                             "and --tls-key %d/machine.key (deploy/loader-agent.service)")
    return tls


@contextmanager
def delivering(fleet: FleetSettings, profile: MachineProfile,
               ask: list[tuple[str, float]] | None = None
               ) -> Iterator[tuple[Spool, Uplink, threading.Event]]:
    """The spool, a running uplink to the collector (its hello asking after the logs
    ``ask``, (key, the start this run would give it), and claiming that start for those
    the spool has not registered), and an event set by SIGINT/SIGTERM; all torn down
    (signals restored) on exit."""
    spool = Spool(fleet.spool, profile.id, fleet.customer, retain_days=fleet.retain_days,
                  retain_max=fleet.retain_max)
    tls = tls_files(fleet, profile.id)
    ask = ask or []
    hello = msgspec.structs.replace(hello_for(profile, fleet.customer),
                                    ask=[k for k, _ in ask],
                                    claim=[(k, t) for k, t in ask if not spool.has_log(k)])
    uplink = Uplink(spool, fleet.connect, hello,
                    batch=fleet.batch, config_file=fleet.config, tls=tls)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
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


def register(spool: Spool, key: str, samples: Samples, start_time: float,
             known: dict[str, float] | None = None,
             given: float | None = None) -> tuple[int, float]:
    """(first seq, start time) of a recorded log in the spool, the same whenever it is
    replayed (or run --realtime) again. A log in epoch time numbers its cycles from its
    own start (in 0.1 s), whatever the spool: a cycle lasts more than 0.1 s, so logs of
    one machine cannot overlap. A log in relative time new to the spool that the
    collector knows (``known``: key -> start, Uplink.known_logs) keeps the start it was
    first replayed with, so its cycles are the ones stored already. ``given``: the
    --start-time asked for, warned of when another start is kept."""
    t0 = float(samples.t[0])
    own = int(math.floor(t0 * 10)) if t0 > EPOCH_THRESHOLD else None
    if own is None and known and key in known and not spool.has_log(key):
        start_time = known[key]
    first, kept = spool.register_log(key, start_time, len(samples) + 1, own,
                                     report=own is None)
    if own is None and given is not None and abs(given - kept) > 1e-6:
        log.warning("this log was first replayed with start time %s; keeping it so its "
                    "cycles keep their identity", datetime.fromtimestamp(kept, UTC))
    return first, kept


def wait_synced(uplink: Uplink, spool: Spool, stop: threading.Event, connect: list[str],
                deadline: float | None = None, log_key: str | None = None) -> bool:
    """Before numbering anything, a spool that never met a collector learns where the
    machine's sequence stands there. Says so once, then every WAIT_NOTICE s. False when
    stopped or past ``deadline`` (time.monotonic). With ``log_key`` (a log in relative
    time the spool has not registered), a spool that has met one waits up to ASK_WAIT s
    for this run's hello to learn whether the collector knows the log (replayed through
    another spool: ``uplink.known_logs``), then goes on without (identified offline)."""
    if spool.synced():
        if log_key is not None and not spool.has_log(log_key):
            _ask(uplink, stop, connect, deadline)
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


def _ask(uplink: Uplink, stop: threading.Event, connect: list[str],
         deadline: float | None) -> None:
    until = time.monotonic() + ASK_WAIT
    if deadline is not None:
        until = min(until, deadline)
    while not uplink.synced.wait(0.05):
        if stop.is_set():
            return
        if time.monotonic() > until:
            log.warning("the collector at %s did not answer: this log gets its own start "
                        "time (had another spool replayed it there, its cycles would be "
                        "stored again at the new times)", ", ".join(connect))
            return


def report_quarantine(spool: Spool, before: int) -> int:
    """Name the summaries quarantined since ``before`` on stderr; how many there were."""
    new = spool.quarantined()[before:]
    if new:
        shown = "; ".join(f"seq {q}: {why}" for q, why in new[:5])
        more = f" (and {len(new) - 5} more)" if len(new) > 5 else ""
        print(f"error: {len(new)} summaries could not be delivered and are quarantined in "
              f"the spool {spool.dir}: {shown}{more}; once the cause is fixed, `loader-agent "
              f"quarantine --spool {spool.dir} --release` puts them back", file=sys.stderr)
    return len(new)


def check_fleet_ids(customer: str, profile: MachineProfile, profile_path: str) -> None:
    """``customer`` and the profile's machine id are ids (shared/ids.py) and the hello is
    one the collector accepts (max_load, model), or UsageError naming the option or the
    profile file."""
    check_id(customer, "--customer")
    check_id(profile.id, f"{profile_path}: machine.id")
    why = wire.check_hello(hello_for(profile, customer))
    if why is not None:          # the collector would refuse this machine's hello
        raise UsageError(f"{profile_path}: {why}")


def hello_for(profile: MachineProfile, customer: str) -> wire.Hello:
    return wire.Hello(wire.SCHEMA_VERSION, customer, profile.id, profile.model,
                      profile.max_load, f"loader-agent {__version__}")
