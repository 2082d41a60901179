"""Read a sensor log (CSV or Parquet, docs/log-format.md) into :class:`Samples`, validated.

DuckDB parses the file (multi-threaded, typed), numpy validates it; no Python
loop runs over rows. A file that breaks the contract raises
:class:`LogFormatError` naming the file, the column and the first offending row
(data rows count from 1; for CSV that is file line row+1).

Handled, not refused (docs/log-format.md):
- NaN or empty sensor cells are gaps: the identifier holds the last valid value.
- Repeated timestamps: later duplicates are dropped by the identifier.
- Jitter and missing samples: every rule works on time, not sample counts.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from shared import duck
from shared.errors import LogFormatError
from shared.signals import (
    COLUMNS,
    GAP_MAX,
    OIL_TEMP_RANGE,
    REQUIRED_COLUMNS,
    SENSOR_COLUMNS,
    TIME_MAX,
    OperatorColumn,
    Samples,
)

__all__ = ["read_log", "validate", "check_oil_temp"]

_NUMERIC = [*COLUMNS, "lift_pressure", "oil_temp"]


def _columns(con, path: Path, is_parquet: bool) -> list[str]:
    if is_parquet:
        rel = con.sql("SELECT * FROM read_parquet(?) LIMIT 0", params=[str(path)])
        return list(rel.columns)
    with path.open(newline="", encoding="utf-8-sig", errors="replace") as fh:   # a BOM
        try:
            header = next(csv.reader(fh), None)
        except csv.Error as e:        # a field past csv's limit (128 KiB), a NUL
            raise LogFormatError(f"{path}: line 1: not a CSV header row: {e}") from None
    if not header:
        raise LogFormatError(f"{path}: empty file, expected a CSV header row")
    return [h.strip() for h in header]


def _source(path: Path, is_parquet: bool, numeric: list[str], all_varchar: bool = False,
            cols: list[str] | None = None) -> str:
    """The table function reading the log; ``cols``: a CSV's header, to skip DuckDB's sniffer.

    With the header known (read by ``_columns``), every column gets its type (the
    numeric ones DOUBLE, the rest text) and the dialect the header was read with (comma,
    double quotes), so DuckDB does not sniff the file, which it would do twice, binding
    the query and running it (a fifth of the typed read of a 10-hour log). A header it
    could not take as it stands (a name twice or empty) leaves the sniffer to cope.
    """
    p = str(path).replace("'", "''")
    if is_parquet:
        return f"read_parquet('{p}')"
    nulls = "nullstr=['', 'NA', 'null']"
    if all_varchar:
        return f"read_csv('{p}', header=true, {nulls}, auto_detect=true, all_varchar=true)"
    if cols and all(cols) and len(set(cols)) == len(cols):
        spec = ", ".join("'{}': '{}'".format(c.replace("'", "''"),
                                              "DOUBLE" if c in numeric else "VARCHAR")
                         for c in cols)
        return (f"read_csv('{p}', header=true, {nulls}, auto_detect=false, delim=',', "
                f"quote='\"', escape='\"', columns={{{spec}}})")
    types = ", ".join(f"'{c}': 'DOUBLE'" for c in numeric)
    return f"read_csv('{p}', header=true, {nulls}, auto_detect=true, types={{{types}}})"


def _find_bad_value(con, path: Path, is_parquet: bool, present: list[str],
                    error: Exception) -> LogFormatError | None:
    """Slow path, only after a failed typed read (``error``): find the first cell that is
    not a number, even with the spaces around it trimmed; a file that is not even text
    in columns (a row with too few or too many fields) is refused with DuckDB's own
    account of where, not an internal error. None: every cell is a number once trimmed
    (a writer that pads its fields): read it so (``_padded``)."""
    import duckdb
    src = _source(path, is_parquet, present, all_varchar=True)
    best: tuple[int, str, str] | None = None
    for col in present:
        q = (f'SELECT rn, v FROM (SELECT row_number() OVER () AS rn, trim("{col}") AS v '
             f"FROM {src}) WHERE v IS NOT NULL AND v <> '' AND TRY_CAST(v AS DOUBLE) IS NULL "
             f"ORDER BY rn LIMIT 1")
        try:
            row = con.execute(q).fetchone()
        except duckdb.Error:
            first = str(error).strip().splitlines()
            return LogFormatError(f"{path}: cannot be parsed as a sensor log"
                                  + (f": {first[0]}" if first else ""))
        if row and (best is None or row[0] < best[0]):
            best = (int(row[0]), col, str(row[1]))
    if best is None:
        return None
    rn, col, v = best
    return LogFormatError(f"{path}: column '{col}', row {rn}: expected a number, found {v!r}")


def _padded(con, path: Path, is_parquet: bool, numeric: list[str], sel: str) -> dict:
    """The log read as text, its numbers trimmed of the spaces around them (slower; only
    where the typed read failed and every cell is a number once trimmed)."""
    import duckdb
    src = _source(path, is_parquet, numeric, all_varchar=True)
    trimmed = ", ".join(f"NULLIF(trim(\"{c}\"), '') AS \"{c}\"" for c in numeric)
    try:
        return con.sql(f"SELECT {sel} FROM (SELECT * REPLACE ({trimmed}) FROM {src})"
                       ).fetchnumpy()
    except duckdb.Error as e:
        first = str(e).strip().splitlines()
        raise LogFormatError(f"{path}: cannot be parsed as a sensor log"
                             + (f": {first[0]}" if first else "")) from None


def _sampled_names(path: Path, cols: list[str], head: int = 1000, spread: int = 64) -> set[str]:
    """Operator names on the first lines of a CSV file and on lines spread over it.

    A guess, never trusted: the reader dictionary-encodes the operator column in DuckDB
    against the names it expects, a name missing from the guess still comes through
    (found by a second pass over the file, only slower) and a wrong one costs nothing.
    Operators drive for hours, so lines spread over the file meet nearly all of them
    (the first rows alone would miss a second shift's).
    """
    k = cols.index("operator")
    size = path.stat().st_size
    with path.open("rb") as fh:
        lines = [fh.readline() for _ in range(head + 1)][1:]       # after the header
        for i in range(1, spread):
            fh.seek(size * i // spread)
            fh.readline()                       # the rest of a line cut by the seek
            lines.append(fh.readline())
    names = set()
    for line in lines:
        try:            # line by line: one past csv's field limit is no name to guess
            row = next(csv.reader([line.decode("utf-8", "replace")]), [])
        except csv.Error:
            continue
        if len(row) > k:
            names.add(row[k])
    return names


def _operator_names(con, path: Path, is_parquet: bool, src: str, cols: list[str]) -> list[str]:
    """The names to dictionary-encode the operator column against (see _sampled_names),
    never the empty one (an empty cell is no operator)."""
    if not is_parquet:
        return sorted(_sampled_names(path, cols) - {""})
    import duckdb
    try:   # columnar: the whole column is cheap to read, so the guess is exact
        rows = con.execute(f'SELECT DISTINCT CAST("operator" AS VARCHAR) FROM {src}').fetchall()
    except duckdb.Error:
        return []    # the typed read below fails and says why
    return sorted(r[0] for r in rows if r[0])


def read_log(path: str | Path) -> Samples:
    """Parse and validate one log file. Raises :class:`LogFormatError`."""
    import duckdb  # here, not at import: a live agent reading CAN or stdin never needs it

    path = Path(path)
    if not path.is_file():
        raise LogFormatError(f"{path}: no such log file")
    with path.open("rb") as fh:            # Parquet by its name, or by its magic bytes
        is_parquet = path.suffix.lower() in (".parquet", ".pq") or fh.read(4) == b"PAR1"
    con = duck.connect()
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
        src = _source(path, is_parquet, numeric, cols=cols)
        # NULL (an empty cell, a gap) as NaN in SQL: numpy gets plain arrays, not masked
        # ones to fill and copy
        sel = ", ".join(f"COALESCE(CAST(\"{c}\" AS DOUBLE), 'NaN'::DOUBLE) AS \"{c}\""
                        for c in numeric)
        if "operator" in cols:
            # dictionary-encoded in DuckDB: a small integer per row against the names
            # expected (a Python string per row and its conversion cost more than the
            # whole typed read); -2 marks a name not expected, read in a second pass
            con.execute("CREATE TEMP TABLE op_guess (name VARCHAR)")
            con.execute("INSERT INTO op_guess SELECT unnest(?::VARCHAR[])",
                        [_operator_names(con, path, is_parquet, src, cols)])
            con.execute("CREATE TYPE op_names AS ENUM (SELECT name FROM op_guess)")
            sel += (f", COALESCE(CAST(enum_code(TRY_CAST({_NAME} AS op_names)) AS INTEGER), "
                    f'CASE WHEN {_NAME} IS NULL THEN -1 ELSE -2 END) AS "op_code"')
        try:
            res = con.sql(f"SELECT {sel} FROM {src}").fetchnumpy()
        except duckdb.Error as e:
            bad = _find_bad_value(con, path, is_parquet, numeric, e)
            if bad is not None:
                raise bad from None
            res = _padded(con, path, is_parquet, numeric, sel)
        op = _operators(con, src, res.pop("op_code")) if "operator" in cols else None
    finally:
        con.close()
    arrays: dict[str, np.ndarray | None] = {}
    for c in numeric:
        arrays[c] = np.ascontiguousarray(res[c], dtype=np.float64)
    s = Samples.from_columns(arrays, op)
    validate(s, str(path))
    return s


#: the operator cell as text (a column of numbers may have been sniffed as numbers), an
#: empty one as NULL (a Parquet file may hold "")
_NAME = 'NULLIF(CAST("operator" AS VARCHAR), \'\')'


def _operators(con, src: str, code: np.ndarray) -> OperatorColumn:
    """The operator column, coded against the ENUM ``op_names``.

    ``code`` indexes its names, -1 for an empty cell, -2 for a name not among them: only
    then is the column read again, the text of those rows alone (NULL elsewhere), and
    their names are coded after the expected ones.
    """
    names = list(con.execute("SELECT enum_range(NULL::op_names)").fetchall()[0][0])
    codes = np.ascontiguousarray(code, dtype=np.int32)
    rows = np.flatnonzero(codes == -2)
    if rows.size:
        other = con.sql(f"SELECT CASE WHEN TRY_CAST({_NAME} AS op_names) IS NULL THEN {_NAME}"
                        f' END AS "other" FROM {src}').fetchnumpy()["other"]
        extra, inv = np.unique(np.asarray(np.ma.getdata(other)[rows], dtype=object).astype(str),
                               return_inverse=True)
        codes[rows] = len(names) + inv.astype(np.int32)
        names += extra.tolist()
    return OperatorColumn(codes, tuple(names))


def _first(mask: np.ndarray) -> int:
    return int(np.argmax(mask)) + 1  # 1-based data row


def _first_gap(t: np.ndarray, block: int = 1 << 20) -> int:
    """The 1-based row of the first sample more than GAP_MAX after the one before, or 0
    (by blocks: a float per row of a whole log is not needed)."""
    for i in range(0, len(t) - 1, block):
        a = t[i:i + block + 1]
        gap = a[1:] - a[:-1] > GAP_MAX
        if gap.any():
            return i + _first(gap) + 1
    return 0


def validate(s: Samples, where: str) -> None:
    """Check the contract's hard rules; NaN sensor cells are gaps and pass."""
    t = s.t
    if len(t) == 0:
        raise LogFormatError(f"{where}: no samples (header only)")
    bad = ~np.isfinite(t)
    if bad.any():
        r = _first(bad)
        raise LogFormatError(f"{where}: column 't', row {r}: time is missing or not finite")
    far = np.abs(t) > TIME_MAX
    if far.any():
        r = _first(far)
        raise LogFormatError(f"{where}: column 't', row {r}: time {float(t[r - 1])} lies "
                             f"beyond 2100-01-01 ({TIME_MAX:.0f} Unix s)")
    back = t[1:] < t[:-1]              # no array of differences: a bool per row
    if back.any():
        r = _first(back) + 1
        raise LogFormatError(
            f"{where}: column 't', row {r}: time goes backwards "
            f"({float(t[r - 1])} after {float(t[r - 2])})")
    r = _first_gap(t)
    if r:
        raise LogFormatError(
            f"{where}: column 't', row {r}: {float(t[r - 1] - t[r - 2]):.0f} s after the "
            f"sample before (at most {GAP_MAX:.0f} s: a corrupt time stamp?)")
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
    for name in (c for c in SENSOR_COLUMNS if c not in ("direction", "lift_pressure",
                                                         "oil_temp")):
        a = getattr(s, name)
        inf = np.isinf(a)
        if inf.any():
            r = _first(inf)
            raise LogFormatError(f"{where}: column '{name}', row {r}: infinite value")
    if s.oil_temp is not None:
        check_oil_temp(s.oil_temp, where)


def check_oil_temp(a: np.ndarray, where: str) -> None:
    """``oil_temp`` (degC) within OIL_TEMP_RANGE; NaN is a gap and passes."""
    lo, hi = OIL_TEMP_RANGE
    with np.errstate(invalid="ignore"):
        off = (a < lo) | (a > hi)
    if off.any():
        r = _first(off)
        raise LogFormatError(
            f"{where}: column 'oil_temp', row {r}: {float(a[r - 1]):g} degC is no hydraulic "
            f"oil temperature (expected {lo:g} to {hi:g} degC; a Kelvin or Fahrenheit signal?)")
