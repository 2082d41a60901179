"""``fleet-collector watch``: the machines' live status as it arrives, as candump shows
a bus.

Subscribes, through the running collector that holds a database (its sidecar file,
collector/query/remote.py), to the machines' presence (the liveliness tokens
``fleet/<customer>/*/alive`` the agents hold while connected; those present when the
watch starts are said first) and, for each machine online, to its ``status`` messages
(``fleet/<customer>/<machine>/status``, wire.Status). Zenoh's callbacks only put what
arrives on a bounded queue (a slow terminal must not stall Zenoh's threads); what does
not fit is counted as dropped and said at the end.
"""

from __future__ import annotations

import datetime as dt
import json
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import zenoh

from collector.ingest.sidecar import sidecar_path
from collector.query.remote import collector_info, tls_of
from shared import wire
from shared.errors import UsageError, WireError
from shared.ids import RESERVED_CUSTOMERS
from shared.zconfig import client_config, open_session

__all__ = ["Event", "watch_endpoints", "status_event", "presence_event", "line", "as_json",
           "watch", "QUEUE_MAX",
           "MACHINES_MAX"]

#: messages waiting to be printed; past it they are dropped (and counted)
QUEUE_MAX = 10000
#: machines followed at once (a subscriber each)
MACHINES_MAX = 10000


@dataclass(frozen=True)
class Event:
    """One thing seen: a ``status`` (``msg``) or a machine coming ``online`` or going
    offline (``presence``), at ``at`` (Unix s: the status's own time, or when the
    presence changed here)."""

    kind: str
    customer: str
    machine: str
    at: float
    msg: wire.Status | None = None
    online: bool | None = None


def watch_endpoints(db: str) -> tuple[list[str], tuple[str, str, str] | None]:
    """Where the collector holding ``db`` takes sessions (its listen endpoints, a
    wildcard address as loopback) and the TLS files to reach it with."""
    if not Path(db).exists():
        raise UsageError(f"{db}: no such database")
    if not sidecar_path(db).exists():
        raise UsageError(f"{db}: no running collector holds it (no {sidecar_path(db).name} "
                         "beside it): watch needs `fleet-collector serve --db` running")
    info = collector_info(db)
    eps = [e.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")
           for e in info.get("listen", [])]
    if not eps:
        raise UsageError(f"{sidecar_path(db)}: names no endpoint of the collector")
    return eps, tls_of(info)


def status_event(key: str, payload: bytes) -> Event:
    """A status message on ``key``; WireError if it is not one."""
    customer, machine, leaf = wire.keys.parse(key)
    msg = wire.decode(payload)
    if leaf != "status" or not isinstance(msg, wire.Status):
        raise WireError(f"{key}: not a status message")
    return Event("status", customer, machine, msg.t, msg=msg)


def presence_event(key: str, online: bool, now: float | None = None) -> Event:
    customer, machine, _ = wire.keys.parse(key)
    return Event("presence", customer, machine, time.time() if now is None else now,
                 online=online)


def _iso(t: float) -> str:
    return dt.datetime.fromtimestamp(t, dt.UTC).isoformat(timespec="milliseconds") \
        .replace("+00:00", "Z")


def _state(msg: wire.Status) -> str:
    """The cycle kinds in progress, each once with how far its most advanced match is,
    most advanced first; idle when none."""
    if not msg.states:
        return "idle"
    best: dict[str, float] = {}
    for kind, _, p in msg.states:
        best[kind] = max(best.get(kind, 0.0), p)
    by = sorted(best.items(), key=lambda kp: (-kp[1], kp[0]))
    return ", ".join(f"{kind} {round(100 * p)}%" for kind, p in by)


def line(e: Event) -> str:
    """One line: time (UTC), customer/machine, then the state, the last event and how
    long the cycle in progress has run, or online/offline."""
    who = f"{e.customer}/{e.machine}"
    if e.msg is None:
        return f"{_iso(e.at)}  {who}  {'online' if e.online else 'offline'}"
    m = e.msg
    last = "no event yet" if m.last_event is None else (
        f"last {m.last_event}" + ("" if m.last_event_t is None
                                  else f" {m.t - m.last_event_t:.1f} s ago"))
    since = "no cycle" if m.in_cycle_since is None else \
        f"in cycle since {_iso(m.in_cycle_since)[11:]} ({m.t - m.in_cycle_since:.1f} s)"
    return f"{_iso(m.t)}  {who}  {_state(m)}  {last}  {since}"


def as_json(e: Event) -> str:
    """One JSON object (a line of JSON Lines)."""
    out: dict[str, Any] = {"type": e.kind, "time": _iso(e.at), "customer": e.customer,
                           "machine": e.machine}
    if e.msg is None:
        out["online"] = e.online
    else:
        m = e.msg
        out.update(t=m.t, last_event=m.last_event, last_event_t=m.last_event_t,
                   in_cycle_since=m.in_cycle_since,
                   states=[{"kind": k, "state": s, "progress": p} for k, s, p in m.states])
    return json.dumps(out)


class _Inbox:
    """What Zenoh's callbacks hand over: (kind, key, payload or online), on a bounded
    queue; what does not fit is counted in ``dropped``."""

    def __init__(self) -> None:
        self.q: queue.Queue[tuple[str, str, Any]] = queue.Queue(QUEUE_MAX)
        self.dropped = 0

    def put(self, item: tuple[str, str, Any]) -> None:
        if item[1].split("/")[1:2] and item[1].split("/")[1] in RESERVED_CUSTOMERS:
            return          # a collector's own token (fleet/collector/<name>/alive)
        try:
            self.q.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def on_status(self, sample: Any) -> None:
        self.put(("status", str(sample.key_expr), sample.payload.to_bytes()))

    def on_alive(self, sample: Any) -> None:
        self.put(("alive", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))


def _event(kind: str, key: str, data: Any, err: TextIO, bad: int) -> Event | None:
    """What arrived as an Event; None (said for the first ten) when it is not one."""
    try:
        return status_event(key, data) if kind == "status" else presence_event(key, data)
    except (WireError, UsageError) as x:
        if bad < 10:
            print(f"note: {key[:200]}: left out: {x}", file=err)
        return None


def _follow(s: zenoh.Session, subs: dict[tuple[str, str], Any], e: Event,
            box: _Inbox) -> None:
    """Subscribe to a machine's status when it comes online, and end that when it goes
    offline. One subscriber per machine on its own key, not one on a wildcard: with
    TLS the collector's access control lets each machine see declarations on its own
    keys only, so a wildcard subscriber never reaches the agent, which then publishes
    nothing."""
    who = (e.customer, e.machine)
    if e.online and who not in subs and len(subs) < MACHINES_MAX:
        subs[who] = s.declare_subscriber(wire.keys.status(*who), box.on_status)
    elif not e.online and who in subs:
        subs.pop(who).undeclare()


def watch(db: str, customer: str | None, out: TextIO, err: TextIO, as_lines: bool = True,
          count: int | None = None, duration: float | None = None,
          stop: threading.Event | None = None,
          ready: Callable[[], None] | None = None) -> int:
    """Print what arrives until ``count`` statuses were printed, ``duration`` seconds
    passed or ``stop`` is set; the number of statuses printed."""
    eps, tls = watch_endpoints(db)
    stop = stop or threading.Event()
    box = _Inbox()

    who = customer or "*"
    shown, bad = 0, 0
    end = None if duration is None else time.monotonic() + duration
    with open_session(client_config(eps, tls),
                      f"cannot reach the collector at {', '.join(eps)}") as s:
        alive = s.liveliness().declare_subscriber(wire.keys.every_machine(who, "alive"),
                                                  box.on_alive, history=True)
        subs: dict[tuple[str, str], Any] = {}
        print(f"watching {'every customer' if customer is None else 'customer ' + customer}"
              f"'s machines through the collector at {', '.join(eps)}", file=err, flush=True)
        if ready is not None:
            ready()
        try:
            while not stop.is_set() and (count is None or shown < count):
                wait = 0.2 if end is None else min(0.2, end - time.monotonic())
                if wait <= 0:
                    break
                try:
                    kind, key, data = box.q.get(timeout=wait)
                except queue.Empty:
                    continue
                e = _event(kind, key, data, err, bad)
                if e is None:
                    bad += 1
                    continue
                if e.kind == "presence":
                    _follow(s, subs, e, box)
                out.write((line(e) if as_lines else as_json(e)) + "\n")
                out.flush()
                shown += e.kind == "status"
        finally:
            for sub in [alive, *subs.values()]:
                sub.undeclare()
    if box.dropped:
        print(f"note: {box.dropped} messages dropped: they came faster than they were "
              "printed", file=err)
    return shown
