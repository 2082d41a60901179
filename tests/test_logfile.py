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
    assert s.operator.text().tolist() == ["op0", "op1", "op0"]


def test_empty_and_null_operators_in_parquet_are_no_operator(tmp_path):
    pq = tmp_path / "log.parquet"
    duckdb.sql(f"""COPY (SELECT i * 0.1 AS t, 10.0 AS shaft_speed, 1.0 AS direction, 2.0 AS gear,
                   -30.0 AS lift_angle, 0.0 AS tilt_angle, 25.0 AS ls_pressure,
                   6.0 AS fuel_rate, ['a', '', NULL, 'b', 'a'][i + 1] AS operator
                   FROM range(5) r(i)) TO '{pq}' (FORMAT parquet)""")
    op = read_log(pq).operator
    assert op.names == ("a", "b") and op.codes.tolist() == [0, -1, -1, 1, 0]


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


def test_a_spreadsheet_s_byte_order_mark_and_padded_numbers_read(tmp_path):
    """A CSV saved with a UTF-8 byte order mark (as spreadsheets write it) and one whose
    writer pads its fields with spaces read as the plain file does; a padded cell that
    is no number is still named with its row."""
    plain = read_log(write(tmp_path, GOOD))
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + write(tmp_path, GOOD).read_bytes())
    padded = tmp_path / "pad.csv"                         # CRLF, as spreadsheets save
    padded.write_bytes((HEADER + "\r\n" + "".join(" , ".join(r.split(",")) + " \r\n"
                                                  for r in GOOD)).encode())
    for p in (bom, padded):
        s = read_log(p)
        for c in ("t", "shaft_speed", "lift_angle", "ls_pressure", "fuel_rate"):
            np.testing.assert_array_equal(getattr(s, c), getattr(plain, c), err_msg=f"{p} {c}")
    blank = write(tmp_path, [GOOD[0], "0.1, ,1,2,-30,0,25,6 "], name="blank.csv")
    assert np.isnan(read_log(blank).shaft_speed[1])          # a cell of spaces: a gap
    bad = write(tmp_path, [GOOD[0], " 0.1 , fast ,1,2,-30,0,25,6"], name="badpad.csv")
    with pytest.raises(LogFormatError, match="column 'shaft_speed', row 2: expected a "
                                             "number, found 'fast'"):
        read_log(bad)


def test_parquet_is_known_by_its_magic_bytes_whatever_its_name(tmp_path):
    csv = write(tmp_path, GOOD)
    pq = tmp_path / "log.bin"
    duckdb.sql(f"COPY (SELECT * FROM read_csv('{csv}')) TO '{pq}' (FORMAT parquet)")
    np.testing.assert_array_equal(read_log(pq).lift_angle, read_log(csv).lift_angle)


def _operator_oracle(path):
    """The operator column as DuckDB reads it, row by row: text, empty or NULL as ""."""
    from agent.source.logfile import _source
    rows = duckdb.sql(f'SELECT CAST("operator" AS VARCHAR) FROM {_source(path, False, [])}')
    return ["" if v is None else v for (v,) in rows.fetchall()]


# names met once, late, longer than the rest, quoted, with a comma or a quote, unicode,
# empty cells and DuckDB's null strings
NAMES = ["anna"] * 1500 + ["Bo"] * 900 + ["", "NA", '"Östen, the night shift"', "O'Neil"] \
    + ["anna"] * 600 + ["x" * 40] + ["Bo"] * 300


@pytest.mark.parametrize("guess", ["sampled", "none", "wrong", "short"])
def test_operator_names_whatever_the_guess(tmp_path, monkeypatch, guess):
    # the reader dictionary-encodes the operator column against names it guesses from a
    # few lines; a name not guessed must come through all the same, never truncated
    import agent.source.logfile as lf
    if guess != "sampled":
        fake = {"none": set(), "wrong": {"zed", "Anna "}, "short": {"Bo"}}[guess]
        monkeypatch.setattr(lf, "_sampled_names", lambda *a, **k: set(fake))
    rows = [f"{i * 0.02:.2f},10,1,2,-30,0,25,6,{n}" for i, n in enumerate(NAMES)]
    p = write(tmp_path, rows, header=HEADER + ",operator")
    s = read_log(p)
    want = _operator_oracle(p)
    assert s.operator.text().tolist() == want
    # coded: each name once (a guessed one met nowhere too), never the empty one, 4 bytes
    # a row
    names = s.operator.names
    assert len(set(names)) == len(names) and "" not in names and set(want) - {""} <= set(names)
    assert s.operator.codes.dtype == np.int32
    assert "Östen, the night shift" in want and "x" * 40 in want and want.count("") == 2


def test_numeric_operator_ids_read_as_duckdb_reads_them(tmp_path):
    # an operator column of numbers may be sniffed as a number: each row reads as DuckDB's
    # text of it, as before the column was dictionary-encoded (the guess is the file's text)
    for ids in (["007"] * 5 + ["12"], ["7", "7", "12", "", "3"], ["1.50", "2", "1.50"]):
        rows = [f"{i * 0.02:.2f},10,1,2,-30,0,25,6,{n}" for i, n in enumerate(ids)]
        p = write(tmp_path, rows, header=HEADER + ",operator")
        assert read_log(p).operator.text().tolist() == _operator_oracle(p)


NUMERIC = HEADER.split(",")
ODD_BUT_VALID = {   # name: the file's text; each read exactly as DuckDB's sniffer reads it
    "crlf": HEADER + "\r\n" + "\r\n".join(GOOD) + "\r\n",
    "no final newline": HEADER + "\n" + "\n".join(GOOD),
    "blank last line": HEADER + "\n" + "\n".join(GOOD) + "\n\n",
    "spaces": HEADER.replace(",", ", ") + "\n" + "\n".join(r.replace(",", ", ") for r in GOOD),
    "quoted": HEADER + "\n" + "\n".join(",".join(f'"{v}"' for v in r.split(",")) for r in GOOD),
    "exponents, signs, nan": HEADER + "\n0.0,1e1,+1,2,-3e1,NaN,25,6\n0.1,nan,1,2,-30,0,25,6",
    "null strings": HEADER + "\n0.0,,1,2,,0,NA,6\n0.1,10,,2,-30,null,25,",
    "extra columns": HEADER + ',temp,note\n' + "\n".join(f'{r},{i},"a, b"' for i, r in
                                                           enumerate(GOOD)),
}


@pytest.mark.parametrize("name", list(ODD_BUT_VALID))
def test_odd_but_valid_csv_reads_as_the_sniffer_reads_it(tmp_path, name):
    # the reader gives DuckDB the header's columns and types instead of letting it sniff
    # the file; what it reads must not change
    p = tmp_path / "log.csv"
    p.write_bytes(ODD_BUT_VALID[name].encode())
    types = ", ".join(f"'{c}': 'DOUBLE'" for c in NUMERIC)
    sel = ", ".join(f'"{c}"' for c in NUMERIC)
    want = duckdb.sql(f"SELECT {sel} FROM read_csv('{p}', header=true, nullstr=['', 'NA', "
                      f"'null'], auto_detect=true, types={{{types}}})").fetchnumpy()
    s = read_log(p)
    for c in NUMERIC:
        np.testing.assert_array_equal(getattr(s, c), np.ma.filled(want[c], np.nan), err_msg=c)


@pytest.mark.parametrize("row", ["0.1,10,1", "0.1,10,1,2,-30,0,25,6,9"])
def test_a_row_with_too_few_or_too_many_fields_is_refused(tmp_path, row):
    p = write(tmp_path, [GOOD[0], row])
    with pytest.raises(LogFormatError, match="cannot be parsed as a sensor log: .*Line: 3"):
        read_log(p)


def test_one_column_list_for_samples_and_logs(tmp_path):
    """shared.signals.LOG_COLUMNS is the one list: Samples' fields, a simulated log's
    header, and what the reader gives back."""
    from dataclasses import fields

    from agent.simulate.generate import Scenario, simulate, write_log
    from shared.signals import COLUMNS, LOG_COLUMNS, REQUIRED_COLUMNS, Samples
    assert tuple(f.name for f in fields(Samples)) == LOG_COLUMNS
    assert COLUMNS == tuple(REQUIRED_COLUMNS) and COLUMNS[0] == "t"
    log = simulate(Scenario("cols", "experienced", "gravel", "short", duration=60, seed=1))
    path = write_log(log, tmp_path)["log"]
    # a run without an oil temperature has no oil_temp column (its logs as they were)
    assert tuple(path.read_text().splitlines()[0].split(",")) == LOG_COLUMNS[:-1]
    assert LOG_COLUMNS[-1] == "oil_temp"
    s = read_log(path)
    assert s.lift_pressure is not None and s.operator is not None and s.oil_temp is None
    warm = simulate(Scenario("cols", "experienced", "gravel", "short", duration=60, seed=1,
                             oil_temp=20.0, warm_to=50.0))
    path = write_log(warm, tmp_path / "warm")["log"]
    assert tuple(path.read_text().splitlines()[0].split(",")) == LOG_COLUMNS
    s = read_log(path)
    assert s.oil_temp is not None and 19.0 <= s.oil_temp.min() < s.oil_temp.max()
    assert s.oil_temp.max() <= 50.0 - 30.0 * np.exp(-s.t[-1] / 900.0) + 1.5   # warming


# -- the optional oil_temp column --------------------------------------------------------


def test_oil_temp_is_read_with_gaps_and_missing_means_not_known(tmp_path):
    s = read_log(write(tmp_path, [r + c for r, c in zip(GOOD, (",41.5", ",", ",NaN"),
                                                            strict=True)],
                       header=HEADER + ",oil_temp"))
    assert s.oil_temp is not None
    np.testing.assert_allclose(s.oil_temp, [41.5, np.nan, np.nan])   # empty, NaN: gaps
    assert read_log(write(tmp_path, GOOD, name="no.csv")).oil_temp is None
    pq = tmp_path / "log.parquet"
    src = write(tmp_path, [r + ",40" for r in GOOD], header=HEADER + ",oil_temp", name="p.csv")
    duckdb.sql(f"COPY (SELECT * FROM read_csv('{src}')) TO '{pq}' (FORMAT parquet)")
    np.testing.assert_allclose(read_log(pq).oil_temp, [40, 40, 40])


@pytest.mark.parametrize("value, row", [("313.2", 2), ("-60", 3), ("inf", 2)])
def test_an_implausible_oil_temp_names_file_column_and_row(tmp_path, value, row):
    rows = [r + ",40" for r in GOOD]
    rows[row - 1] = GOOD[row - 1] + "," + value
    p = write(tmp_path, rows, header=HEADER + ",oil_temp")
    with pytest.raises(LogFormatError, match=rf"log.csv: column 'oil_temp', row {row}: "
                                             r".* degC is no hydraulic oil temperature"):
        read_log(p)
    # the limits themselves are plausible
    ok = [r + c for r, c in zip(GOOD, (",-50", ",150", ",20"), strict=True)]
    assert read_log(write(tmp_path, ok, header=HEADER + ",oil_temp")).oil_temp[1] == 150


def test_stdin_reads_oil_temp(tmp_path):
    import io

    from agent.source.live import StdinCsv
    text = HEADER + ",oil_temp\n" + "\n".join(r + c for r, c in zip(GOOD, (",30", ",", ",31"),
                                                                     strict=True)) + "\n"
    chunks = list(StdinCsv(io.StringIO(text), start_time=0.0).chunks())
    got = np.concatenate([c.oil_temp for c in chunks])
    np.testing.assert_allclose(got, [30, np.nan, 31])
    assert all(c.oil_temp is None for c in StdinCsv(io.StringIO(HEADER + "\n" + GOOD[0]),
                                                    start_time=0.0).chunks())
    with pytest.raises(LogFormatError, match="stdin .*line 2.*oil_temp.*200"):
        list(StdinCsv(io.StringIO(HEADER + ",oil_temp\n" + GOOD[0] + ",200\n"),
                      start_time=0.0).chunks())
    with pytest.raises(LogFormatError, match="stdin: line 2, column oil_temp: expected a "
                                             "number"):
        list(StdinCsv(io.StringIO(HEADER + ",oil_temp\n" + GOOD[0] + ",warm\n"),
                      start_time=0.0).chunks())
