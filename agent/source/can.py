"""CAN inputs: J1939 frames decoded with a DBC, resampled onto one time base.

Signals arrive at different rates and out of step; the :class:`Resampler` turns them
into samples on a fixed grid (``rate_hz``) in bounded memory. Policy: each column takes
its latest value; a value older than ``hold`` seconds is a gap (NaN, which the
identifier treats as a data gap), never held forever; a bus that goes silent makes
every column a gap. Silence, a signal that stops updating, undecodable frames and
unknown identifiers are counted and logged once per episode.

Sources: :func:`read_can_log` for recorded candump ``.log``, ``.asc`` and ``.blf``
files (python-can's readers), :class:`CanBusSource` for a live bus (SocketCAN on the
machine, python-can's virtual bus in tests). Install with the ``[can]`` extra.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agent.source import CAN_SUFFIXES
from shared.errors import LogFormatError, UsageError
from shared.extras import existing_log, need
from shared.signals import EPOCH_THRESHOLD, TIME_MAX, Samples
from shared.tomlfile import parse_toml

__all__ = ["CanMapping", "Resampler", "read_can_log", "CanBusSource", "CAN_SUFFIXES"]

log = logging.getLogger("agent.can")

#: one mapped signal: (log column, DBC signal, scale, offset)
Signal = tuple[str, str, float, float]
#: one frame: (time s, arbitration id, data)
Frame = tuple[float, int, bytes]
#: optional log columns a CAN mapping may feed (docs/log-format.md)
OPTIONAL = ("oil_temp",)
#: s: the longest silence a recorded log may hold: the resampler writes a gap sample per
#: grid time through it (an hour at 50 Hz: 180 000 samples, a second's work)
SILENCE_MAX = 3600.0


#: Hz: the resampling grid's rate; s: how long a value holds (a wider grid or hold is no
#: resampling, a finer grid unbounded work)
RATE_RANGE, HOLD_RANGE = (1.0, 1000.0), (0.001, 60.0)


def _number(mapping: str | Path, key: str, v: object, lo: float = -math.inf,
            hi: float = math.inf) -> float:
    """A mapping's number ``key``: finite and within lo..hi, else refused naming it."""
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
            or not lo <= v <= hi:
        rng = f" in {lo:g} to {hi:g}" if math.isfinite(lo) else ""
        raise UsageError(f"{mapping}: {key} must be a finite number{rng}, got {v!r}")
    return float(v)


def _names(mapping: str | Path, label: str, spec: object) -> tuple[str, str]:
    """(message, signal) of a mapping's entry."""
    if not isinstance(spec, dict) or not isinstance(spec.get("message"), str) \
            or not isinstance(spec.get("signal"), str):
        raise UsageError(f"{mapping}: {label} needs message and signal")
    return spec["message"], spec["signal"]


def _resample(mapping: str | Path, r: Any) -> tuple[float, float]:
    """The [resample] table's rate_hz and hold."""
    if not isinstance(r, dict):
        raise UsageError(f"{mapping}: [resample] must be a table")
    return (_number(mapping, "[resample] rate_hz", r.get("rate_hz", 50.0), *RATE_RANGE),
            _number(mapping, "[resample] hold", r.get("hold", 0.5), *HOLD_RANGE))


def _cantools():
    return need("cantools", "can", "CAN inputs")


@dataclass
class CanMapping:
    """Which DBC signal feeds which column; from the DBC and the mapping TOML."""

    db: Any                       # a cantools Database (cantools has no type information)
    by_id: dict[int, tuple[Any, list[Signal]]]   # frame id -> (cantools Message, signals)
    gear: tuple[str, str]
    rate_hz: float = 50.0
    hold: float = 0.5
    #: the optional columns (OPTIONAL) the mapping feeds, in order
    optional: tuple[str, ...] = ()
    #: s: a column's own ``hold`` where its entry sets one (a slow signal)
    holds: dict[str, float] = field(default_factory=dict)

    @staticmethod
    def load(dbc: str | Path, mapping: str | Path) -> CanMapping:
        cantools = _cantools()
        try:
            db = cantools.database.load_file(str(dbc))
        except (OSError, ValueError, Exception) as e:  # cantools raises several kinds
            raise UsageError(f"{dbc}: cannot load the DBC: {e}") from None
        try:
            text = Path(mapping).read_text("utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise UsageError(f"{mapping}: cannot read the CAN mapping: {e}") from None
        m = parse_toml(text, f"{mapping}: the CAN mapping", UsageError)
        by_id: dict[int, tuple[Any, list[Signal]]] = {}

        def add(col: str, msg_name: str, sig: str, scale: float, offset: float) -> None:
            try:
                msg = db.get_message_by_name(msg_name)
            except KeyError:
                raise UsageError(f"{mapping}: {col}: no message {msg_name!r} in {dbc}") from None
            if sig not in [s.name for s in msg.signals]:
                raise UsageError(f"{mapping}: {col}: no signal {sig!r} in {msg_name}")
            by_id.setdefault(msg.frame_id, (msg, []))[1].append((col, sig, scale, offset))

        def column(col: str, spec: Any) -> None:
            add(col, *_names(mapping, f"[columns] {col}", spec),
                _number(mapping, f"[columns] {col}.scale", spec.get("scale", 1.0)),
                _number(mapping, f"[columns] {col}.offset", spec.get("offset", 0.0)))

        cols = m.get("columns", {})
        for col in ("shaft_speed", "fuel_rate", "lift_angle", "tilt_angle", "ls_pressure"):
            if col not in cols:
                raise UsageError(f"{mapping}: [columns] has no {col}")
            column(col, cols[col])
        optional = tuple(c for c in OPTIONAL if c in cols)
        holds = {}
        for col in optional:
            column(col, cols[col])
            if "hold" in cols[col]:
                holds[col] = _number(mapping, f"[columns] {col}.hold", cols[col]["hold"],
                                     *HOLD_RANGE)
        gear = _names(mapping, "[gear]", m.get("gear", {}))
        add("_gear", *gear, 1.0, 0.0)
        rate, hold = _resample(mapping, m.get("resample", {}))
        return CanMapping(db, by_id, gear, rate, hold, optional, holds)


@dataclass
class Resampler:
    """Frames in (time order), samples out on a fixed grid; bounded state.

    Before a frame at time t is applied, every grid time before t is emitted with the
    values then known, so each sample holds the latest value at its own time."""

    mapping: CanMapping
    _last: dict[str, tuple[float, float]] = field(default_factory=dict)   # col -> (t, value)
    _next: float | None = None
    _last_frame: float = -math.inf
    _rows: list[tuple[float, ...]] = field(default_factory=list)
    stats: dict[str, int] = field(default_factory=lambda: {
        "frames": 0, "unknown": 0, "bad": 0, "silences": 0, "stale": 0})
    _silent: bool = False
    _stale: set[str] = field(default_factory=set)

    _ORDER = ("shaft_speed", "_gear", "lift_angle", "tilt_angle", "ls_pressure", "fuel_rate")

    def _order(self) -> tuple[str, ...]:
        """The columns of a row after ``t``: the required, then the mapped optional ones."""
        return self._ORDER + self.mapping.optional

    def _emit_until(self, t: float, inclusive: bool) -> None:
        if self._next is None:
            return
        period = 1.0 / self.mapping.rate_hz
        holds = [self.mapping.holds.get(c, self.mapping.hold) for c in self._order()]
        while self._next < t or (inclusive and self._next <= t):
            g = self._next
            row = [g]
            for col, hold in zip(self._order(), holds, strict=True):
                tv = self._last.get(col)
                if tv is None:
                    row.append(math.nan)
                    continue
                fresh = g - tv[0] <= hold
                if not fresh and col not in self._stale:
                    self._stale.add(col)
                    self.stats["stale"] += 1
                    log.warning("%s stopped updating at %.3f: marked as a gap", col, tv[0])
                elif fresh:
                    self._stale.discard(col)
                row.append(tv[1] if fresh else math.nan)
            silent = g - self._last_frame > self.mapping.hold
            if silent and not self._silent:
                self.stats["silences"] += 1
                log.warning("CAN bus silent since %.3f: samples are gaps", self._last_frame)
            self._silent = silent
            self._rows.append(tuple(row))
            self._next = g + period

    def feed(self, t: float, arbitration_id: int, data: bytes | bytearray) -> None:
        self.stats["frames"] += 1
        self._emit_until(t, inclusive=False)
        self._last_frame = t
        entry = self.mapping.by_id.get(arbitration_id)
        if entry is None:
            self.stats["unknown"] += 1
            return
        msg, cols = entry
        try:
            values = msg.decode(bytes(data), decode_choices=False)
        except Exception:
            self.stats["bad"] += 1
            if self.stats["bad"] == 1:
                log.warning("undecodable frame 0x%x at %.3f (counting further ones)",
                            arbitration_id, t)
            return
        for col, sig, scale, offset in cols:
            raw = float(values[sig])
            if col in self.mapping.optional and _not_available(msg, sig, raw):
                raw = math.nan
            self._last[col] = (t, raw * scale + offset)
        if self._next is None:
            period = 1.0 / self.mapping.rate_hz
            self._next = math.ceil(t / period) * period

    def samples_until(self, t_now: float) -> Samples | None:
        """The grid samples up to ``t_now`` not handed out yet."""
        self._emit_until(t_now, inclusive=True)
        if not self._rows:
            return None
        a = np.array(self._rows, dtype=np.float64)
        self._rows = []
        g = a[:, 2]
        return Samples(t=np.ascontiguousarray(a[:, 0]),
                       shaft_speed=np.ascontiguousarray(a[:, 1]),
                       direction=np.sign(g), gear=np.abs(g),
                       lift_angle=np.ascontiguousarray(a[:, 3]),
                       tilt_angle=np.ascontiguousarray(a[:, 4]),
                       ls_pressure=np.ascontiguousarray(a[:, 5]),
                       fuel_rate=np.ascontiguousarray(a[:, 6]),
                       oil_temp=(np.ascontiguousarray(a[:, 7 + self.mapping.optional.index(
                           "oil_temp")]) if "oil_temp" in self.mapping.optional else None))


def _not_available(msg: Any, sig: str, value: float) -> bool:
    """J1939 sends a value above the signal's range for "error" (0xFE) and "not
    available" (0xFF): a gap, not a reading."""
    mx = msg.get_signal_by_name(sig).maximum
    return mx is not None and value > mx


def read_can_log(path: str | Path, mapping: CanMapping) -> Samples:
    """A recorded CAN log (candump .log, .asc, .blf) as resampled samples."""
    can = need("can", "can", "CAN logs")
    path = existing_log(path)
    rs = Resampler(mapping)
    parts = []
    last_t = -math.inf
    try:
        for msg in can.LogReader(str(path)):
            _check_stamp(path, rs.stats["frames"] + 1, msg.timestamp, last_t)
            last_t = msg.timestamp
            rs.feed(msg.timestamp, msg.arbitration_id, msg.data)
            if rs.stats["frames"] % 5000 == 0:
                s = rs.samples_until(last_t)
                if s is not None:
                    parts.append(s)
    except LogFormatError:
        raise
    except (ValueError, OSError) as e:
        raise LogFormatError(f"{path}: cannot read CAN log: {e}") from None
    s = rs.samples_until(last_t)
    if s is not None:
        parts.append(s)
    if not parts:
        raise LogFormatError(f"{path}: no decodable frames of the mapping's messages")
    log.info("%s: %d frames (%d unknown ids, %d undecodable), %d silences", path,
             rs.stats["frames"], rs.stats["unknown"], rs.stats["bad"], rs.stats["silences"])
    out = Samples.concat(parts)
    if out.oil_temp is not None:
        from agent.source.logfile import check_oil_temp
        check_oil_temp(out.oil_temp, str(path))
    return out


def _check_stamp(path: Path, n: int, t: float, last: float) -> None:
    """Frame ``n`` (1-based: a candump log's line, blank lines aside) stamped ``t`` after a
    frame stamped ``last``: refused if absurd, before any work is done on it."""
    if not -TIME_MAX <= t <= TIME_MAX:          # NaN too
        raise LogFormatError(f"{path}: frame {n}: time stamp {t} lies beyond 2100-01-01 "
                             f"({TIME_MAX:.0f} Unix s)")
    if t < last:
        raise LogFormatError(f"{path}: frame {n}: time stamp {t} goes back in time "
                             f"(after {last})")
    if math.isfinite(last) and t - last > SILENCE_MAX:
        raise LogFormatError(f"{path}: frame {n}: time stamp {t} comes {t - last:.0f} s after "
                             f"the frame before (a silence of at most {SILENCE_MAX:.0f} s; a "
                             "corrupt stamp, or split the log there)")


class CanBusSource:
    """A live bus for ``loader-agent run --can CHANNEL``: chunks every ``period`` s."""

    def __init__(self, mapping: CanMapping, channel: str, interface: str = "socketcan",
                 period: float = 0.1, bus=None, speed: float = 1.0) -> None:
        """``speed``: data time runs this many times faster than receive time (for
        playing recorded traffic onto a bus faster than real time; 1 on a machine)."""
        import can
        self.mapping = mapping
        self.bus = bus or can.Bus(channel=channel, interface=interface)
        self.period = period
        self.speed = speed
        self.offset = 0.0
        self.resampler = Resampler(mapping)
        self._t0: float | None = None

    def _data_time(self, t: float) -> float:
        if self._t0 is None:
            self._t0 = t
        return self._t0 + (t - self._t0) * self.speed

    def chunks(self, until: float | None = None) -> Iterator[Samples]:
        """Every ``period`` s, the samples up to the newest frame read, never past it
        while frames flow: a frame handed over late (a reader behind its bus, an
        adapter's transfer delay) is applied before any grid time after its stamp is
        emitted. Once the bus has been silent for longer than the hold, the output runs
        on to now, as gaps."""
        end = None if until is None else time.monotonic() + until
        next_out = time.time() + self.period
        newest: tuple[float, float] | None = None      # (receive time, data time)
        while end is None or time.monotonic() < end:
            msg = self.bus.recv(timeout=max(next_out - time.time(), 0.0))
            if msg is not None:
                # an adapter's epoch stamp, else (relative, or corrupt) the time of reading
                ts = msg.timestamp if EPOCH_THRESHOLD < msg.timestamp <= TIME_MAX \
                    else time.time()
                newest = (time.time(), self._data_time(ts))
                self.resampler.feed(newest[1], msg.arbitration_id, msg.data)
            now = time.time()
            if now >= next_out:
                next_out = now + self.period
                if newest is not None and (now - newest[0]) * self.speed <= self.mapping.hold:
                    upto = newest[1]
                else:
                    upto = self._data_time(now)     # silent: gaps up to now
                s = self.resampler.samples_until(upto)
                if s is not None and len(s):
                    yield s


def encode_frames(samples: Samples, mapping: CanMapping,
                  rates: dict[str, float] | None = None) -> list[Frame]:
    """The frames a machine would send for ``samples`` (for tests and simulation):
    each message at its own rate (Hz), in time order."""
    rates = rates or {}
    inv = {}
    for fid, (msg, cols) in mapping.by_id.items():
        inv[msg.name] = (fid, msg, cols)
    out: list[Frame] = []
    t = samples.t
    for name, (fid, msg, cols) in inv.items():
        if any(col != "_gear" and getattr(samples, col) is None for col, *_ in cols):
            continue      # an optional column the samples do not have: never sent
        rate = rates.get(name, 50.0)
        grid = np.arange(t[0], t[-1], 1.0 / rate)
        idx = np.clip(np.searchsorted(t, grid, "right") - 1, 0, len(t) - 1)
        for g, i in zip(grid.tolist(), idx.tolist(), strict=True):
            sig: dict[str, float] = {s.name: 0 for s in msg.signals}
            gap = False
            val: float
            for col, sname, scale, offset in cols:
                if col == "_gear":
                    d, gr = samples.direction[i], samples.gear[i]
                    gap |= bool(np.isnan(d) or np.isnan(gr))
                    val = 0 if gap or d == 0 else int(d) * max(int(gr), 1)
                else:
                    x = getattr(samples, col)[i]
                    gap |= bool(np.isnan(x))
                    val = 0.0 if gap else (x - offset) / scale
                sig[sname] = val
            if not gap:   # a sensor with no value sends nothing (the receiver sees a gap)
                out.append((float(g), fid, msg.encode(sig, scaling=True, strict=False)))
    out.sort(key=lambda x: x[0])
    return out
