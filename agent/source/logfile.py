"""Read a sensor log (CSV or Parquet, SPEC section 1) into :class:`Samples`, validated.

DuckDB parses the file (multi-threaded, typed), numpy validates it; no Python
loop runs over rows. A file that breaks the contract raises
:class:`LogFormatError` naming the file, the column and the first offending row
(data rows count from 1; for CSV that is file line row+1).

Handled, not refused (see README, "Input handling"):
- NaN or empty sensor cells are gaps: the identifier holds the last valid value.
- Repeated timestamps: later duplicates are dropped by the identifier.
- Jitter and missing samples: every rule works on time, not sample counts.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from shared.errors import LogFormatError
from shared.signals import REQUIRED_COLUMNS, Samples

__all__ = ["read_log", "validate"]

_NUMERIC = [c for c in REQUIRED_COLUMNS] + ["lift_pressure"]


def _columns(con, path: Path, is_parquet: bool) -> list[str]:
    if is_parquet:
        rel = con.sql("SELECT * FROM read_parquet(?) LIMIT 0", params=[str(path)])
        return list(rel.columns)
    with path.open(newline="", encoding="utf-8", errors="replace") as fh:
        header = next(csv.reader(fh), None)
    if not header:
        raise LogFormatError(f"{path}: empty file, expected a CSV header row")
    return [h.strip() for h in header]


def _source(path: Path, is_parquet: bool, numeric: list[str], all_varchar: bool = False) -> str:
    p = str(path).replace("'", "''")
    if is_parquet:
        return f"read_parquet('{p}')"
    opts = "header=true, nullstr=['', 'NA', 'null'], auto_detect=true"
    if all_varchar:
        return f"read_csv('{p}', {opts}, all_varchar=true)"
    types = ", ".join(f"'{c}': 'DOUBLE'" for c in numeric)
    return f"read_csv('{p}', {opts}, types={{{types}}})"


def _find_bad_value(con, path: Path, is_parquet: bool, present: list[str]) -> LogFormatError:
    """Slow path, only after a failed typed read: find the first cell that is not a number."""
    src = _source(path, is_parquet, present, all_varchar=True)
    best: tuple[int, str, str] | None = None
    for col in present:
        q = (f'SELECT rn, v FROM (SELECT row_number() OVER () AS rn, trim("{col}") AS v '
             f"FROM {src}) WHERE v IS NOT NULL AND v <> '' AND TRY_CAST(v AS DOUBLE) IS NULL "
             f"ORDER BY rn LIMIT 1")
        row = con.execute(q).fetchone()
        if row and (best is None or row[0] < best[0]):
            best = (int(row[0]), col, str(row[1]))
    if best is None:
        return LogFormatError(f"{path}: cannot be parsed as a sensor log")
    rn, col, v = best
    return LogFormatError(f"{path}: column '{col}', row {rn}: expected a number, found {v!r}")


def read_log(path: str | Path) -> Samples:
    """Parse and validate one log file. Raises :class:`LogFormatError`."""
    import duckdb  # here, not at import: a live agent reading CAN or stdin never needs it

    path = Path(path)
    if not path.is_file():
        raise LogFormatError(f"{path}: no such log file")
    is_parquet = path.suffix.lower() in (".parquet", ".pq")
    con = duckdb.connect()
    try:
        try:
            cols = _columns(con, path, is_parquet)
        except duckdb.Error as e:
            raise LogFormatError(f"{path}: not a readable Parquet file: {e}") from None
        missing = [c for c in REQUIRED_COLUMNS if c not in cols]
        if missing:
            raise LogFormatError(
                f"{path}: missing required column(s) {', '.join(missing)}; "
                f"found {', '.join(cols) or 'none'}")
        numeric = [c for c in _NUMERIC if c in cols]
        sel = ", ".join(f'CAST("{c}" AS DOUBLE) AS "{c}"' for c in numeric)
        if "operator" in cols:
            sel += ', CAST("operator" AS VARCHAR) AS "operator"'
        try:
            res = con.sql(f"SELECT {sel} FROM {_source(path, is_parquet, numeric)}").fetchnumpy()
        except duckdb.Error:
            raise _find_bad_value(con, path, is_parquet, numeric) from None
    finally:
        con.close()
    arrays: dict[str, np.ndarray | None] = {}
    for c in numeric:
        a = res[c]
        if np.ma.isMaskedArray(a):
            a = a.filled(np.nan)
        arrays[c] = np.ascontiguousarray(a, dtype=np.float64)
    op = res.get("operator")
    if op is not None:
        # a fixed-width unicode array: compares in C (operator changes are found fast)
        op = np.asarray(np.ma.filled(op, "") if np.ma.isMaskedArray(op) else op, dtype=object)
        op[np.equal(op, None)] = ""
        op = op.astype(str)
    s = Samples(
        t=arrays["t"], shaft_speed=arrays["shaft_speed"], direction=arrays["direction"],
        gear=arrays["gear"], lift_angle=arrays["lift_angle"], tilt_angle=arrays["tilt_angle"],
        ls_pressure=arrays["ls_pressure"], fuel_rate=arrays["fuel_rate"],
        lift_pressure=arrays.get("lift_pressure"), operator=op,
    )
    validate(s, str(path))
    return s


def _first(mask: np.ndarray) -> int:
    return int(np.argmax(mask)) + 1  # 1-based data row


def validate(s: Samples, where: str) -> None:
    """Check the contract's hard rules; NaN sensor cells are gaps and pass."""
    t = s.t
    if len(t) == 0:
        raise LogFormatError(f"{where}: no samples (header only)")
    bad = ~np.isfinite(t)
    if bad.any():
        r = _first(bad)
        raise LogFormatError(f"{where}: column 't', row {r}: time is missing or not finite")
    back = np.diff(t) < 0
    if back.any():
        r = _first(back) + 1
        raise LogFormatError(
            f"{where}: column 't', row {r}: time goes backwards "
            f"({float(t[r - 1])} after {float(t[r - 2])})")
    with np.errstate(invalid="ignore"):
        neg = s.shaft_speed < 0
    if neg.any():
        r = _first(neg)
        raise LogFormatError(
            f"{where}: column 'shaft_speed', row {r}: negative speed {float(s.shaft_speed[r - 1])} "
            "(the sensor measures magnitude only)")
    d = s.direction
    with np.errstate(invalid="ignore"):
        off = ~np.isnan(d) & (d != -1) & (d != 0) & (d != 1)
    if off.any():
        r = _first(off)
        raise LogFormatError(
            f"{where}: column 'direction', row {r}: expected -1, 0 or 1, found {float(d[r - 1]):g}")
    for name in ("shaft_speed", "gear", "lift_angle", "tilt_angle", "ls_pressure", "fuel_rate"):
        a = getattr(s, name)
        inf = np.isinf(a)
        if inf.any():
            r = _first(inf)
            raise LogFormatError(f"{where}: column '{name}', row {r}: infinite value")
