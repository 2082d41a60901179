"""What to do with each queued item, decided before anything is written.

A message that cannot be decoded, has an unsupported version, or claims another
machine or customer than its key is planned as a rejection with the reason; every
summary and operating hour of a batch is checked on its own (shared/wire.py's rules).
Planning never raises, whatever the item holds.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from shared import wire
from shared.ids import id_problem, is_id

__all__ = ["Plan", "plan_item", "validate", "log_ok", "MAX_PAYLOAD"]

log = logging.getLogger("collector.ingest")

MAX_PAYLOAD = 4 << 20   # bytes


@dataclass
class Plan:
    """One queued item's fate. ``kind``: skip (nothing to do), busy (a message put off
    by the rate limit, to count), presence, reject, hello or batch."""

    kind: str
    key: str = ""
    #: the Zenoh query to answer (None: no reply is due)
    query: Any = None
    payload: bytes = b""
    reason: str | None = None
    msg: wire.IngestBatch | wire.Hello | None = None
    customer: str = ""
    machine: str = ""
    online: bool = False
    good: list[wire.CycleSummary] = field(default_factory=list)
    bad: list[tuple[wire.CycleSummary, str]] = field(default_factory=list)
    ops: list[wire.OperatingHour] = field(default_factory=list)
    bad_ops: list[tuple[wire.OperatingHour, str]] = field(default_factory=list)
    #: the batch's replayed logs (key, start time) that are plausible; others are dropped
    logs: list[tuple[str, float]] = field(default_factory=list)


def plan_item(kind: str, item: Any, now: float) -> Plan:
    """What to do with one queued item (kind "busy": (key, why); "presence": (key, sample
    kind); "query": a Zenoh query), decided without writing anything; never raises."""
    if kind == "busy":
        return Plan("busy", key=item[0], reason=item[1])
    if kind == "presence":
        return _presence(*item)
    query = item
    key = str(query.key_expr)
    plan = Plan("reject", key=key, query=query)
    try:
        plan.payload = query.payload.to_bytes() if query.payload is not None else b""
        msg, reason = validate(key, plan.payload)
        if msg is None:
            plan.reason = reason
            return plan
        plan.msg = msg
        if isinstance(msg, wire.Hello):
            plan.kind = "hello"
            return plan
        for c in msg.cycles:
            why = wire.check_summary(c, now)
            if why is None:
                plan.good.append(c)
            else:
                plan.bad.append((c, why))
        for h in msg.operating:
            why = wire.check_operating(h, now)
            if why is None:
                plan.ops.append(h)
            else:
                plan.bad_ops.append((h, why))
        plan.logs = [(k, t) for k, t in msg.logs[:wire.LOGS_MAX] if log_ok(k, t, now)]
        plan.kind = "batch"
    except Exception as e:         # a fault of this collector: this message's alone
        log.exception("could not validate a message on %s", key)
        plan.kind, plan.reason = "reject", f"internal error: {type(e).__name__}"
    return plan


def log_ok(key: object, start: object, now: float) -> bool:
    """A replayed log's registration is a content key and a start time its cycles may
    have (2000-01-01 to a day ahead: summaries outside are refused, and a start kept
    for them would refuse the log's every later replay)."""
    return (isinstance(key, str) and 0 < len(key) <= wire.LOG_KEY_MAX and key.isprintable()
            and isinstance(start, float) and wire.EPOCH_MIN <= start <= now + 86400.0)


def _presence(key: str, sample_kind: str) -> Plan:
    try:
        cust, mach, _ = wire.keys.parse(key)
    except wire.WireError:
        return Plan("skip")
    if id_problem(cust, "customer") is not None or not is_id(mach):
        return Plan("skip")     # the collectors' own tokens (fleet/collector/<name>/alive)
    return Plan("presence", customer=cust, machine=mach,
                online=sample_kind.upper().endswith("PUT"))


def validate(key: str, payload: bytes) -> tuple[wire.IngestBatch | wire.Hello | None,
                                                str | None]:
    """The message on ``key`` if it may be stored, else None and the reason."""
    if len(payload) > MAX_PAYLOAD:
        return None, f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}"
    try:
        cust, mach, leaf = wire.keys.parse(key)
    except wire.WireError as e:
        return None, str(e)
    for part, what in ((cust, "customer"), (mach, "machine id")):
        why = id_problem(part, what)
        if why is not None:
            return None, why
    try:
        decoded = wire.decode(payload)
    except wire.WireError as e:
        return None, str(e)
    msg: wire.IngestBatch | wire.Hello
    if leaf == "ingest" and isinstance(decoded, wire.IngestBatch):
        msg = decoded
    elif leaf == "hello" and isinstance(decoded, wire.Hello):
        msg = decoded
    else:
        return None, f"a {type(decoded).__name__} message does not belong on {key}"
    if not wire.MIN_VERSION <= msg.v <= wire.MAX_ACCEPTED:
        return None, f"schema version {msg.v} not accepted ({wire.MIN_VERSION}-" \
                     f"{wire.MAX_ACCEPTED})"
    if msg.customer != cust or msg.machine != mach:
        return None, (f"payload names {ascii(msg.customer)[1:-1][:80]}/"
                      f"{ascii(msg.machine)[1:-1][:80]} but was sent on {cust}/{mach}")
    if isinstance(msg, wire.Hello):
        why = wire.check_hello(msg)
        if why is not None:
            return None, why
    return msg, None
