"""Everything that crosses the wire between loader agents and the fleet collector.

MessagePack, via msgspec. Every message is a tagged, array-like Struct, so a
message is ``[tag, field, field, ...]``: compact, and one decoder dispatches on
the tag. Schema evolution (msgspec's rules, see docs/wire.md):

- fields are only ever appended, with defaults: an older decoder ignores the
  trailing elements of a newer message, a newer decoder fills defaults into an
  older one; a field's type never changes;
- every envelope carries ``v``, the sender's schema version; the collector
  accepts MIN_VERSION..MAX_ACCEPTED and records anything else as rejected.

Golden encodings are pinned in tests/test_wire.py.
"""

from __future__ import annotations

import math
import re
from typing import TypeVar

import msgspec

from shared.errors import WireError
from shared.ids import id_problem
from shared.keys import keys

__all__ = ["SCHEMA_VERSION", "MIN_VERSION", "MAX_ACCEPTED", "CycleSummary", "IngestBatch",
           "OperatingHour", "check_operating", "check_hello", "SEQ_MAX", "EDITS_MAX",
           "Hello", "Ack", "Nack", "Status", "SqlQuery", "SqlResult", "CycleRequest",
           "CycleSignals", "Message", "Encodable", "encode", "decode", "decode_as", "keys",
           "WireError", "LOGS_MAX", "LOG_KEY_MAX", "EPOCH_MIN"]

#: 2: IngestBatch.operating; 3: Hello.acked, Ack.max_seq/missing/conflicts/instance;
#: 4: CycleSummary.load_sd; 5: IngestBatch.logs, Hello.ask/claim, Ack.logs
SCHEMA_VERSION = 5
MIN_VERSION = 1
#: A collector accepts messages up to this version: newer agents only append fields.
MAX_ACCEPTED = 9


class CycleSummary(msgspec.Struct, array_like=True, frozen=True):
    """One identified cycle. Times are absolute, Unix epoch seconds."""

    seq: int
    kind: str
    start: float
    end: float
    events: str
    distance: float | None
    load: float | None
    fuel: float
    edits: int = 0
    operator: str | None = None
    #: (schema 4) t, one standard deviation of ``load``; None from older agents and for
    #: cycles without a load
    load_sd: float | None = None


class OperatingHour(msgspec.Struct, array_like=True, frozen=True):
    """One machine's operating time in one UTC hour, as measured by one source (a
    replayed log, by its content hash, or a live run): a later report of the same
    (source, hour) replaces the earlier, so a report is idempotent. ``hour`` is the
    hour's start (Unix s, a multiple of 3600); ``logged_s`` the seconds with samples
    (ignition on), ``engine_s`` those with the engine running (fuel flowing),
    ``fuel_l`` the fuel used in the hour, litres."""

    source: str
    hour: int
    logged_s: float
    engine_s: float
    fuel_l: float


class IngestBatch(msgspec.Struct, array_like=True, frozen=True, tag="batch"):
    """Summaries of one machine, sent as the payload of a query on its ingest key, and
    its operating hours (appended in schema 2, with a default: a schema-1 collector
    ignores them, a schema-1 agent's batch has none)."""

    v: int
    customer: str
    machine: str
    cycles: list[CycleSummary]
    operating: list[OperatingHour] = []
    #: (schema 5) replayed logs the collector has not committed: (content key, start, s)
    logs: list[tuple[str, float]] = []


class Hello(msgspec.Struct, array_like=True, frozen=True, tag="hello"):
    """Machine registration, sent (as a query) when an agent connects."""

    v: int
    customer: str
    machine: str
    model: str
    max_load: float
    software: str
    #: (schema 3) inclusive seq ranges the agent still holds as acknowledged (its
    #: retention): the collector answers with those it no longer has
    acked: list[tuple[int, int]] = []
    #: (schema 5) content keys of logs about to be replayed: the collector answers with
    #: the start time each was first replayed with (Ack.logs); and the start this agent
    #: gives those it has not registered, which the collector keeps for a log it does
    #: not know yet (the first hello wins: two spools starting the same log agree)
    ask: list[str] = []
    claim: list[tuple[str, float]] = []


class Ack(msgspec.Struct, array_like=True, frozen=True, tag="ack"):
    """Reply after COMMIT: every summary of the batch is durable (new or duplicate),
    except those listed in ``rejected`` (seq, reason), which are recorded and dropped,
    and those in ``conflicts``: a seq the collector already holds with other content,
    kept in its ``quarantine`` table beside the stored one.

    Appended in schema 3: ``max_seq``, in the reply to a Hello, is the highest seq the
    collector holds for the machine (-1: none), so a new spool numbers after it;
    ``missing`` the ranges of the Hello's ``acked`` that the collector no longer has
    (a restored backup, a lost WAL tail), to be sent again; ``instance`` changes
    whenever the collector restarts, so an agent says hello again to compare. In schema
    5, ``logs``: the (key, start time) of each log a Hello asked for that the collector
    knows (a new spool replays it with that start, so it adds no rows)."""

    v: int
    stored: int
    duplicates: int
    rejected: list[tuple[int, str]] = []
    max_seq: int = -1
    missing: list[tuple[int, int]] = []
    conflicts: list[int] = []
    instance: str = ""
    logs: list[tuple[str, float]] = []


#: a Nack whose reason begins so is no refusal: the sender is over its rate, and sends
#: the same again later
BUSY = "busy:"


class Nack(msgspec.Struct, array_like=True, frozen=True, tag="nack"):
    """Reply to a message refused whole (recorded in the collector's ``rejected``), or
    put off (reason starting with BUSY)."""

    v: int
    reason: str


class Status(msgspec.Struct, array_like=True, frozen=True, tag="status"):
    """Live state for on-board control, published at every decided event."""

    v: int
    machine: str
    t: float
    last_event: str | None
    last_event_t: float | None
    in_cycle_since: float | None
    states: list[tuple[str, int, float]]   # (kind, automaton state, progress 0-1)


class SqlQuery(msgspec.Struct, array_like=True, frozen=True, tag="sql"):
    v: int
    sql: str
    max_rows: int = 10000
    customer: str | None = None      # tenant: the query sees only this customer's rows
    timeout: float = 30.0


class SqlResult(msgspec.Struct, array_like=True, frozen=True, tag="rows"):
    v: int
    columns: list[str]
    types: list[str]
    rows: list[list[object]]
    error: str | None = None
    truncated: bool = False


class CycleRequest(msgspec.Struct, array_like=True, frozen=True, tag="getcycle"):
    """Ask an agent for the raw signals of one of its recent cycles."""

    v: int
    seq: int


class CycleSignals(msgspec.Struct, array_like=True, frozen=True, tag="signals"):
    """The raw samples of one cycle, column by column (t absolute, Unix s)."""

    v: int
    machine: str
    seq: int
    start: float
    end: float
    columns: list[str]
    values: list[list[float]]


Message = (IngestBatch | Hello | Ack | Nack | Status | SqlQuery | SqlResult | CycleRequest
           | CycleSignals)

#: What ``encode`` takes: a message, or a summary on its own (as the spool keeps them).
Encodable = Message | CycleSummary | OperatingHour

_enc = msgspec.msgpack.Encoder()
_dec = msgspec.msgpack.Decoder(Message)

_M = TypeVar("_M", IngestBatch, Hello, Ack, Nack, Status, SqlQuery, SqlResult, CycleRequest,
             CycleSignals)


def encode(msg: Encodable) -> bytes:
    return _enc.encode(msg)


def decode(data: bytes) -> Message:
    """Decode any message; raises WireError naming what was wrong and where, and nothing
    else (deep nesting, integers beyond 64 bits and the like included). The result is
    one of Message's types: narrow it with isinstance or match, or use ``decode_as``."""
    try:
        return _dec.decode(data)
    except msgspec.DecodeError as e:
        raise WireError(f"undecodable message: {e}") from None
    except (RecursionError, OverflowError, ValueError, TypeError, MemoryError) as e:
        raise WireError(f"undecodable message: {type(e).__name__}: {str(e)[:200]}") from None


def decode_as(data: bytes, kind: type[_M]) -> _M:
    """Decode a message that must be a ``kind``; WireError (as ``decode``) otherwise,
    naming the tag expected and the one found."""
    msg = decode(data)
    if not isinstance(msg, kind):
        raise WireError(f"expected a '{_tag(kind)}' message, got '{_tag(type(msg))}'")
    return msg


def _tag(kind: type[msgspec.Struct]) -> str:
    return str(kind.__struct_config__.tag)


#: Bounds of a plausible summary (docs/wire.md). Sequence numbers fit BIGINT and
#: are exact in JSON (2**53 - 1); edits are per cycle; distance is the loaded distance
#: in metres (signed: reversing); load in tonnes; fuel in litres per cycle.
SEQ_MAX = 2**53 - 1
EDITS_MAX = 10_000
DISTANCE_MAX = 10_000.0
LOAD_MAX = 200.0
FUEL_MAX = 1000.0
EVENTS_MAX = 4096
#: a cycle's kind names its pattern: short_/long_<kind> for patterns split by distance
_KIND = re.compile(r"[a-z][a-z0-9_]{0,63}")
_EVENTS = re.compile(r"[abdflu]+")
#: Bounds of a plausible hello: max_load in tonnes (a machine's rated payload, which the
#: machine profile holds to the same range: shared/profile.py), text fields in characters
HELLO_LOAD_MIN, HELLO_LOAD_MAX = 0.1, 100.0
MODEL_MAX = 64
SOFTWARE_MAX = 128
#: replayed logs' registrations per message, and a content key's length; the earliest
#: time a message may carry (Unix s of 2000-01-01)
LOGS_MAX, LOG_KEY_MAX, EPOCH_MIN = 16, 64, 946684800


def _int_in(x: object, lo: int, hi: int) -> bool:
    return type(x) is int and lo <= x <= hi


def _text_ok(x: str, most: int) -> bool:
    return len(x) <= most and x.isprintable()


def check_summary(c: CycleSummary, now: float) -> str | None:
    """Why a summary is not plausible, or None (bounds: docs/wire.md). Times must
    lie in 2000..now+1 day. Never raises on a decoded summary."""
    return (_check_counts(c) or _check_finite(c) or _check_times(c, now)
            or _check_amounts(c) or _check_text(c))


def _check_counts(c: CycleSummary) -> str | None:
    if not _int_in(c.seq, 0, SEQ_MAX):
        return f"seq {c.seq} outside 0..{SEQ_MAX}"
    if not _int_in(c.edits, 0, EDITS_MAX):
        return f"edits {c.edits} outside 0..{EDITS_MAX}"
    return None


def _check_finite(c: CycleSummary) -> str | None:
    for name in ("start", "end", "fuel"):
        x = getattr(c, name)
        if not math.isfinite(x):
            return f"{name} is not finite"
    for name in ("distance", "load", "load_sd"):
        x = getattr(c, name)
        if x is not None and not math.isfinite(x):
            return f"{name} is not finite"
    return None


def _check_times(c: CycleSummary, now: float) -> str | None:
    if not EPOCH_MIN <= c.start <= now + 86400.0:
        return f"start {c.start} outside 2000-01-01 .. now + 1 day"
    if c.end < c.start:
        return f"end {c.end} before start {c.start}"
    if c.end - c.start > 7 * 86400:
        return "cycle longer than a week"
    return None


def _check_amounts(c: CycleSummary) -> str | None:
    if c.distance is not None and not -DISTANCE_MAX <= c.distance <= DISTANCE_MAX:
        return f"distance {c.distance} m outside -{DISTANCE_MAX:g}..{DISTANCE_MAX:g}"
    if c.load is not None and not 0.0 <= c.load <= LOAD_MAX:
        return f"load {c.load} t outside 0..{LOAD_MAX:g}"
    if c.load_sd is not None and not 0.0 <= c.load_sd <= LOAD_MAX:
        return f"load_sd {c.load_sd} t outside 0..{LOAD_MAX:g}"
    if not 0.0 <= c.fuel <= FUEL_MAX:
        return f"fuel {c.fuel} l outside 0..{FUEL_MAX:g}"
    return None


def _check_text(c: CycleSummary) -> str | None:
    if len(c.kind) > 64 or len(c.events) > EVENTS_MAX or (c.operator and len(c.operator) > 256):
        return "oversized text field"
    if not _KIND.fullmatch(c.kind):
        return f"kind {ascii(c.kind)} is not 1-64 of a-z 0-9 _ beginning with a letter"
    if not _EVENTS.fullmatch(c.events):
        return f"events {ascii(c.events[:40])} are not 1..{EVENTS_MAX} of the letters abdflu"
    if c.operator is not None and not c.operator.isprintable():
        return "operator has control or formatting characters"
    return None


def check_hello(h: Hello) -> str | None:
    """Why a hello is not plausible, or None (ids are checked with the key)."""
    for part, what in ((h.customer, "customer"), (h.machine, "machine id")):
        why = id_problem(part, what)
        if why:
            return why
    if not (math.isfinite(h.max_load) and HELLO_LOAD_MIN <= h.max_load <= HELLO_LOAD_MAX):
        return f"max_load {h.max_load} t outside {HELLO_LOAD_MIN:g}..{HELLO_LOAD_MAX:g}"
    if not _text_ok(h.model, MODEL_MAX):
        return f"model must be at most {MODEL_MAX} printable characters"
    if not _text_ok(h.software, SOFTWARE_MAX):
        return f"software must be at most {SOFTWARE_MAX} printable characters"
    for a, b in h.acked:
        if not (_int_in(a, 0, SEQ_MAX) and _int_in(b, 0, SEQ_MAX)):
            return f"acked range {a}..{b} outside 0..{SEQ_MAX}"
    if len(h.ask) > LOGS_MAX or not all(_text_ok(k, LOG_KEY_MAX) for k in h.ask) \
            or len(h.claim) > LOGS_MAX:
        return f"ask: at most {LOGS_MAX} log keys of at most {LOG_KEY_MAX} characters"
    return None


def check_operating(h: OperatingHour, now: float) -> str | None:
    """Why an operating-hour report is not plausible, or None."""
    for name in ("logged_s", "engine_s", "fuel_l"):
        if not math.isfinite(getattr(h, name)) or getattr(h, name) < 0:
            return f"{name} {getattr(h, name)} is not a finite number >= 0"
    if h.hour % 3600 or not EPOCH_MIN <= h.hour <= now + 86400:
        return f"hour {h.hour} is not the start of an hour in 2000-01-01 .. now + 1 day"
    if h.logged_s > 3601.0 or h.engine_s > h.logged_s + 1.0:
        return f"{h.logged_s} s logged, {h.engine_s} s running do not fit in an hour"
    if h.fuel_l > 1000.0:
        return f"{h.fuel_l} l of fuel in an hour"
    if not 0 < len(h.source) <= 200:
        return "source must be 1..200 characters"
    return None
