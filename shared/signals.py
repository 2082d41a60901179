"""The sensor-log contract (docs/log-format.md) and the in-memory sample chunk.

The one list of the log's columns, with their units: the log readers, the writers of
simulated logs, the CAN and MDF mappings' checks and the signal ring take it from here.

A :class:`Samples` chunk is a set of equally long 1-D numpy arrays, one per
column. Streaming stages take chunks of any length, including zero.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["REQUIRED_COLUMNS", "OPTIONAL_COLUMNS", "COLUMNS", "LOG_COLUMNS", "SENSOR_COLUMNS",
           "Samples", "OperatorColumn", "EPOCH_THRESHOLD", "OIL_TEMP_RANGE", "TIME_MAX",
           "GAP_MAX"]

#: Columns every log must have, with their unit, in contract order.
REQUIRED_COLUMNS: dict[str, str] = {
    "t": "s",
    "shaft_speed": "rad/s",
    "direction": "-",
    "gear": "-",
    "lift_angle": "deg",
    "tilt_angle": "deg",
    "ls_pressure": "bar",
    "fuel_rate": "l/h",
}
#: Optional columns. ``lift_pressure`` is a reference sensor only: never used to identify.
#: ``oil_temp`` is the hydraulic oil temperature (J1939 SPN 1638): the load model's
#: temperature term reads it; a log without it has no oil temperature known.
OPTIONAL_COLUMNS: dict[str, str] = {"lift_pressure": "bar", "operator": "-", "oil_temp": "degC"}
#: The required columns' names, in contract order (``t`` first).
COLUMNS: tuple[str, ...] = tuple(REQUIRED_COLUMNS)
#: Every column of a log, in the order a log is written: the required, then the optional.
LOG_COLUMNS: tuple[str, ...] = COLUMNS + tuple(OPTIONAL_COLUMNS)
#: Columns where NaN / empty means a data gap rather than an error.
SENSOR_COLUMNS = tuple(c for c in REQUIRED_COLUMNS if c != "t") + ("lift_pressure", "oil_temp")
#: degC: an ``oil_temp`` outside this range is refused (no hydraulic oil is colder or hotter
#: at work; Kelvin, Fahrenheit or a raw J1939 byte would fall outside)
OIL_TEMP_RANGE = (-50.0, 150.0)
#: ``t`` values above this are Unix epoch seconds, below it relative to the log start.
EPOCH_THRESHOLD = 1e9
#: s: no ``t`` lies beyond this either way (2100-01-01 in Unix s; a relative log is far
#: below it); a larger stamp is corrupt, and the work on it would be unbounded
TIME_MAX = 4102444800.0
#: s: the longest time between two samples of a log (a day): a longer one is a corrupt
#: stamp, never a pause (a cycle would span it, its fuel counted over it)
GAP_MAX = 86400.0


@dataclass(frozen=True, slots=True, eq=False)
class OperatorColumn:
    """The ``operator`` column, coded: row k is ``names[codes[k]]``, no operator (an empty
    cell) where the code is -1. ``names`` holds each name once and never the empty one,
    so two rows have the same operator exactly when their codes are equal.

    A log's operator column is a few names repeated over millions of rows: the codes
    cost 4 bytes a row, where text of fixed width cost 4 bytes a character of the longest
    name (79 MB for a 10-hour log at 50 Hz).
    """

    codes: np.ndarray            # int32, shape (n,)
    names: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.codes.shape[0])

    def __getitem__(self, key: Any) -> OperatorColumn:
        """The rows ``key`` selects (a slice, a mask, indices), against the same names."""
        return OperatorColumn(self.codes[key], self.names)

    def name(self, k: int) -> str:
        """Row ``k``'s operator, "" for none."""
        c = int(self.codes[k])
        return self.names[c] if c >= 0 else ""

    def text(self) -> np.ndarray:
        """Every row's operator as a unicode array, "" for none (for writing a log)."""
        return np.take(np.array([*self.names, ""]), self.codes)   # -1: the "" at the end

    @staticmethod
    def of(values: OperatorColumn | Iterable[Any] | np.ndarray) -> OperatorColumn:
        """Coded from one name per row (text; "" or None for none), in time linear in the
        rows: only the first row of each run of one name is looked at in Python. A column
        coded already is itself (numpy would take it for a sequence of its rows)."""
        if isinstance(values, OperatorColumn):
            return values
        a = np.asarray(values)
        n = a.shape[0]
        if n == 0:
            return OperatorColumn(np.empty(0, dtype=np.int32), ())
        starts = np.concatenate(([0], np.flatnonzero(a[1:] != a[:-1]) + 1))
        runs = ["" if v is None else str(v) for v in a[starts].tolist()]
        names = sorted(set(runs) - {""})
        index = {name: i for i, name in enumerate(names)} | {"": -1}
        codes = np.array([index[r] for r in runs], dtype=np.int32)
        return OperatorColumn(np.repeat(codes, np.diff(np.append(starts, n))), tuple(names))

    @staticmethod
    def concat(parts: list[OperatorColumn]) -> OperatorColumn:
        """The parts one after the other, coded against the names of them all."""
        if parts and all(p.names == parts[0].names for p in parts):
            return OperatorColumn(np.concatenate([p.codes for p in parts]), parts[0].names)
        names = sorted({name for p in parts for name in p.names})
        index = {name: i for i, name in enumerate(names)}
        codes = [np.array([index[x] for x in p.names] + [-1], dtype=np.int32)[p.codes]
                 for p in parts]
        return OperatorColumn(np.concatenate(codes) if codes else np.empty(0, dtype=np.int32),
                              tuple(names))


@dataclass(slots=True)
class Samples:
    """One chunk of samples; every array has shape (n,).

    Units: t s, shaft_speed rad/s (magnitude), direction -1/0/1, gear 0-4,
    lift_angle and tilt_angle deg, ls_pressure bar, fuel_rate l/h; the optional
    lift_pressure bar, operator (names, coded: :class:`OperatorColumn`), oil_temp degC.
    """

    t: np.ndarray
    shaft_speed: np.ndarray
    direction: np.ndarray
    gear: np.ndarray
    lift_angle: np.ndarray
    tilt_angle: np.ndarray
    ls_pressure: np.ndarray
    fuel_rate: np.ndarray
    lift_pressure: np.ndarray | None = None
    operator: OperatorColumn | None = None
    oil_temp: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def slice(self, start: int, stop: int) -> Samples:
        """Rows ``start:stop`` as a new chunk (views, no copy)."""
        return self.take(slice(start, stop))

    def take(self, rows: Any) -> Samples:
        """The rows ``rows`` selects (a slice: views; a mask or indices: copies)."""
        return Samples(
            t=self.t[rows], shaft_speed=self.shaft_speed[rows], direction=self.direction[rows],
            gear=self.gear[rows], lift_angle=self.lift_angle[rows],
            tilt_angle=self.tilt_angle[rows], ls_pressure=self.ls_pressure[rows],
            fuel_rate=self.fuel_rate[rows],
            lift_pressure=None if self.lift_pressure is None else self.lift_pressure[rows],
            operator=None if self.operator is None else self.operator[rows],
            oil_temp=None if self.oil_temp is None else self.oil_temp[rows])

    def chunks(self, size: int) -> Iterator[Samples]:
        """Yield consecutive chunks of ``size`` rows (the last may be shorter)."""
        n = len(self)
        for i in range(0, n, size):
            yield self.slice(i, min(i + size, n))

    @staticmethod
    def from_columns(cols: Mapping[str, np.ndarray | None],
                     operator: OperatorColumn | None = None) -> Samples:
        """A chunk of named columns: every one of COLUMNS (KeyError naming a missing one),
        ``lift_pressure`` and ``oil_temp`` where present (and not None); ``operator`` the
        coded column, or else coded from the names of ``cols["operator"]`` if present."""

        def req(name: str) -> np.ndarray:
            a = cols[name]
            if a is None:
                raise KeyError(name)
            return a
        names = cols.get("operator")
        if operator is None and names is not None:
            operator = OperatorColumn.of(names)
        return Samples(
            t=req("t"), shaft_speed=req("shaft_speed"), direction=req("direction"),
            gear=req("gear"), lift_angle=req("lift_angle"), tilt_angle=req("tilt_angle"),
            ls_pressure=req("ls_pressure"), fuel_rate=req("fuel_rate"),
            lift_pressure=cols.get("lift_pressure"), operator=operator,
            oil_temp=cols.get("oil_temp"))

    @staticmethod
    def concat(parts: list[Samples]) -> Samples:
        """The parts one after the other; an optional column only if every part has it."""
        kw: dict[str, np.ndarray | None] = {}
        for name in LOG_COLUMNS:
            if name != "operator":
                arrs = [getattr(p, name) for p in parts]
                kw[name] = None if any(a is None for a in arrs) else np.concatenate(arrs)
        ops = [p.operator for p in parts if p.operator is not None]
        return Samples.from_columns(
            kw, OperatorColumn.concat(ops) if len(ops) == len(parts) else None)
