"""Signal input: CSV and Parquet logs, validated with errors naming file, column, row."""

from __future__ import annotations

import duckdb
import numpy as np
import pytest

from agent.source.logfile import read_log
from shared.errors import LogFormatError

HEADER = "t,shaft_speed,direction,gear,lift_angle,tilt_angle,ls_pressure,fuel_rate"


def write(tmp_path, rows, header=HEADER, name="log.csv"):
    p = tmp_path / name
    p.write_text(header + "\n" + "\n".join(rows) + "\n")
    return p


GOOD = ["0.0,10,1,2,-30,0,25,6", "0.1,10,1,2,-30,0,25,6", "0.2,11,1,2,-29.5,2.5,30,6.5"]


def test_reads_csv(tmp_path):
    s = read_log(write(tmp_path, GOOD))
    assert len(s) == 3
    assert s.t.dtype == np.float64
    np.testing.assert_allclose(s.lift_angle, [-30, -30, -29.5])
    assert s.lift_pressure is None and s.operator is None


def test_reads_parquet_with_optional_columns(tmp_path):
    csv = write(tmp_path, [r + f",{100 + i},op{i % 2}" for i, r in enumerate(GOOD)],
                header=HEADER + ",lift_pressure,operator")
    pq = tmp_path / "log.parquet"
    duckdb.sql(f"COPY (SELECT * FROM read_csv('{csv}')) TO '{pq}' (FORMAT parquet)")
    s = read_log(pq)
    np.testing.assert_allclose(s.lift_pressure, [100, 101, 102])
    assert list(s.operator) == ["op0", "op1", "op0"]


def test_gaps_and_repeated_timestamps_are_accepted(tmp_path):
    s = read_log(write(tmp_path, ["0.0,10,1,2,-30,,25,6", "0.1,,1,2,-30,0,NA,6",
                                  "0.1,10,1,2,-30,0,25,6"]))
    assert np.isnan(s.tilt_angle[0]) and np.isnan(s.shaft_speed[1])
    assert np.isnan(s.ls_pressure[1])


@pytest.mark.parametrize("rows,header,needle", [
    (GOOD, HEADER.replace(",gear", ""), "missing required column(s) gear"),
    (["0.0,10,1,2,-30,0,25,6", "0.1,fast,1,2,-30,0,25,6"], HEADER,
     "column 'shaft_speed', row 2: expected a number, found 'fast'"),
    (["0.0,10,1,2,-30,0,25,6", "0.2,10,1,2,-30,0,25,6", "0.1,10,1,2,-30,0,25,6"], HEADER,
     "column 't', row 3: time goes backwards"),
    (["0.0,10,1,2,-30,0,25,6", "0.1,-3,1,2,-30,0,25,6"], HEADER,
     "column 'shaft_speed', row 2: negative speed"),
    (["0.0,10,1,2,-30,0,25,6", "0.1,10,2,2,-30,0,25,6"], HEADER,
     "column 'direction', row 2: expected -1, 0 or 1, found 2"),
    (["0.0,10,1,2,-30,0,25,6", ",10,1,2,-30,0,25,6"], HEADER,
     "column 't', row 2: time is missing"),
])
def test_contract_violations_name_file_column_row(tmp_path, rows, header, needle):
    p = write(tmp_path, rows, header)
    with pytest.raises(LogFormatError) as ei:
        read_log(p)
    assert needle in str(ei.value)
    assert str(p) in str(ei.value)


def test_missing_file_and_garbage_parquet(tmp_path):
    with pytest.raises(LogFormatError, match="no such log file"):
        read_log(tmp_path / "nope.csv")
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"not parquet at all")
    with pytest.raises(LogFormatError, match="bad.parquet"):
        read_log(bad)
