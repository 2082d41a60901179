"""Live sources for ``loader-agent run``: anything that yields sample chunks as they come.

A source has ``chunks() -> Iterator[Samples]`` and ``offset`` (seconds to add to
its ``t`` for absolute time). Here: a log replayed at real-time pace (for bench
tests and demos, optionally faster) and CSV lines on stdin; the live CAN bus is
agent/source/can.py's CanBusSource.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Protocol, TextIO

import numpy as np

from agent.source.logfile import read_log, validate
from shared.errors import LogFormatError
from shared.signals import (
    COLUMNS,
    EPOCH_THRESHOLD,
    GAP_MAX,
    REQUIRED_COLUMNS,
    OperatorColumn,
    Samples,
)

__all__ = ["Source", "RealtimeLog", "StdinCsv"]



class Source(Protocol):
    offset: float

    def chunks(self) -> Iterator[Samples]: ...


class RealtimeLog:
    """A recorded log played back at its own pace (``speed`` times faster)."""

    def __init__(self, path: str | Path, speed: float = 1.0, period: float = 0.1,
                 start_time: float | None = None) -> None:
        if not speed > 0:
            raise ValueError(f"--speed must be positive, got {speed}")
        self.samples = read_log(path)
        self.speed, self.period = speed, period
        t0 = float(self.samples.t[0])
        self.offset = 0.0 if t0 > EPOCH_THRESHOLD else (start_time or time.time()) - t0

    def chunks(self) -> Iterator[Samples]:
        s = self.samples
        t0 = float(s.t[0])
        wall0 = time.monotonic()
        i = 0
        n = len(s)
        while i < n:
            now = t0 + (time.monotonic() - wall0) * self.speed
            j = int(np.searchsorted(s.t, now, "right"))
            if j > i:
                yield s.slice(i, j)
                i = j
            else:
                time.sleep(self.period / self.speed if self.speed > 1 else self.period)


def _optional_number(rec: list[str], idx: dict[str, int], col: str,
                     line: int) -> float | None:
    """An optional numeric column of one stdin line: None where the header lacks it,
    NaN for an empty cell (a gap)."""
    if col not in idx:
        return None
    try:
        cell = rec[idx[col]].strip()
        return float(cell) if cell else math.nan
    except (ValueError, IndexError):
        raise LogFormatError(f"stdin: line {line}, column {col}: expected a number, "
                             f"got {rec!r:.200}") from None


#: characters of one line on stdin (a sample line is about 100): a longer one is refused
#: before it is read whole, whatever the stream holds
LINE_MAX = 8192


def _lines(stream: TextIO) -> Iterator[str]:
    """The stream's lines, none longer than LINE_MAX; text that is not UTF-8 is refused
    naming its line."""
    n = 0
    while True:
        n += 1
        try:
            line = stream.readline(LINE_MAX + 1)
        except UnicodeDecodeError:
            raise LogFormatError(f"stdin: line {n}: not UTF-8 text") from None
        if not line:
            return
        if len(line) > LINE_MAX and not line.endswith("\n"):
            raise LogFormatError(f"stdin: line {n}: longer than {LINE_MAX} characters")
        yield line


class StdinCsv:
    """CSV sample lines on a stream (default stdin), header first, one chunk per line as
    it arrives. Each line is validated as it comes; a bad line stops the source with an
    error that names the line."""

    def __init__(self, stream: TextIO | None = None,
                 start_time: float | None = None) -> None:
        self.stream = stream or sys.stdin
        self.offset = 0.0
        self._start_time = start_time

    def chunks(self) -> Iterator[Samples]:
        reader = csv.reader(_lines(self.stream))
        try:
            yield from self._chunks(reader)
        except csv.Error as e:          # a NUL byte, an unclosed quote at the end
            raise LogFormatError(f"stdin: line {reader.line_num}: not a CSV line: {e}") \
                from None

    def _chunks(self, reader: Iterator[list[str]]) -> Iterator[Samples]:
        header = next(reader, None)
        if header is None:
            return
        header = [h.strip() for h in header]
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        if missing:
            raise LogFormatError(f"stdin: missing required column(s) {', '.join(missing)}")
        idx = {c: header.index(c) for c in header}
        line = 1
        first = True
        last_t = math.nan
        for rec in reader:
            line += 1
            try:
                vals = [float(rec[idx[c]]) if rec[idx[c]].strip() else math.nan for c in COLUMNS]
            except (ValueError, IndexError):
                raise LogFormatError(f"stdin: line {line}: expected numbers in columns "
                                     f"{', '.join(COLUMNS)}, got {rec!r:.200}") from None
            # one line, one chunk: a live stream must not wait for the next line
            oil = _optional_number(rec, idx, "oil_temp", line)
            chunk = self._chunk(vals, rec[idx["operator"]] if "operator" in idx else "", line,
                                oil)
            if vals[0] - last_t > GAP_MAX:
                raise LogFormatError(f"stdin: line {line}, column t: {vals[0] - last_t:.0f} s "
                                     f"after the line before (at most {GAP_MAX:.0f} s: a "
                                     "corrupt time stamp?)")
            last_t = vals[0]
            if first:
                self.offset = 0.0 if vals[0] > EPOCH_THRESHOLD else (
                    self._start_time or time.time()) - vals[0]
                first = False
            yield chunk

    @staticmethod
    def _chunk(row: list[float], op: str, line: int, oil: float | None = None) -> Samples:
        """One line's sample; ``op`` its operator, "" for none."""
        a = np.array([row], dtype=np.float64)
        cols: dict[str, np.ndarray | None] = {
            c: np.ascontiguousarray(a[:, k]) for k, c in enumerate(COLUMNS)}
        cols["oil_temp"] = None if oil is None else np.full(1, oil)
        s = Samples.from_columns(
            cols, OperatorColumn(np.zeros(1, dtype=np.int32), (op,)) if op else None)
        validate(s, f"stdin (up to line {line})")
        return s
