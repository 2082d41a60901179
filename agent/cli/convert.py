"""``loader-agent convert LOG --out FILE``: any log the agent reads (CSV, Parquet, a CAN
log with its DBC and mapping, an MDF4 file with its mapping, or standard input) as the
sensor log of docs/log-format.md, CSV or Parquet, as `cantools decode` or
`python -m can.logconvert` turn a bus log into something readable."""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

from agent.cli.identify import add_can_options, load_samples
from shared import duck
from shared.errors import UsageError
from shared.files import check_not_link
from shared.signals import LOG_COLUMNS, Samples

HELP = "convert a CAN, MDF4, CSV or Parquet log into the sensor log (CSV or Parquet)"
DESCRIPTION = """\
Read LOG as identify reads it (a CSV or Parquet log; a CAN log .log/.asc/.blf decoded
with --dbc and --can-map; an MDF4 file with --mdf-map; - for a CSV log on standard
input), check it against the log contract, and write it as the sensor log: the
columns of docs/log-format.md in their order (t, shaft_speed, direction, gear,
lift_angle, tilt_angle, ls_pressure, fuel_rate, then lift_pressure, operator, oil_temp
where the log has them), a gap (NaN) as an empty cell. FILE's suffix chooses the
format: .csv (with a header row) or .parquet. The file is written whole or not at all
(a temporary file beside it, renamed); an existing FILE is kept unless --force.

example:
  loader-agent convert shift.blf --dbc deploy/loader.dbc --can-map deploy/can-mapping.toml \\
      --out shift.csv
  loader-agent identify shift.csv --machine m.toml

exit status: 0 written; 2 bad input (one error line naming the file, column and row).
"""

#: the formats by the output's suffix
FORMATS = {".csv": "FORMAT csv, HEADER", ".parquet": "FORMAT parquet"}


def add_parser(sub) -> None:
    p = sub.add_parser("convert", help=HELP, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", help="the log to read (- : a CSV log on standard input)")
    p.add_argument("--out", required=True, metavar="FILE",
                   help="the sensor log to write, .csv or .parquet")
    p.add_argument("--force", action="store_true", help="replace FILE if it exists")
    add_can_options(p)
    p.set_defaults(run=run)


def columns_of(s: Samples) -> dict:
    """The log's columns in the contract's order, NaN kept (written as empty cells)."""
    cols = {}
    for name in LOG_COLUMNS:
        if name == "operator":
            if s.operator is not None:
                cols[name] = s.operator.text()
            continue
        v = getattr(s, name, None)
        if v is not None:
            cols[name] = v
    return cols


def write_log(s: Samples, out: Path) -> None:
    """``s`` as the sensor log at ``out`` (its suffix: .csv or .parquet), whole or not."""
    fmt = FORMATS[out.suffix.lower()]
    cols = columns_of(s)
    sel = ", ".join(
        (f"NULLIF(\"{c}\", '') AS \"{c}\"" if c == "operator" else
         f"CASE WHEN isnan(\"{c}\") THEN NULL ELSE \"{c}\" END AS \"{c}\"") for c in cols)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=out.suffix, dir=out.parent)
    os.close(fd)
    con = duck.connect()
    try:
        con.register("log", cols)
        target = tmp.replace("'", "''")
        con.execute(f"COPY (SELECT {sel} FROM log) TO '{target}' ({fmt})").fetchall()
        con.close()
        os.replace(tmp, out)
    except BaseException:
        con.close()
        Path(tmp).unlink(missing_ok=True)
        raise


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix.lower() not in FORMATS:
        raise UsageError(f"--out {out}: name a .csv or .parquet file")
    if not out.parent.is_dir():
        raise UsageError(f"--out {out}: no directory {out.parent}")
    check_not_link(out)
    if out.exists() and not args.force:
        raise UsageError(f"--out {out} exists (--force replaces it)")
    if args.log != "-" and Path(args.log).resolve() == out.resolve():
        raise UsageError(f"--out {out} is the log being read")
    samples = load_samples(args)
    write_log(samples, out)
    t = samples.t
    print(f"wrote {out}: {len(t)} samples, {float(t[-1] - t[0]):.1f} s", file=sys.stderr)
    return 0
