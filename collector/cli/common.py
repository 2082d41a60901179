"""What the office commands share: their common options, the one table printer, the
formats of a query's rows (table, CSV, JSON Lines) and the id check of every option."""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from shared import wire
from shared.errors import UsageError
from shared.ids import check_id

__all__ = ["CERT_HELP", "office", "cert_only", "bounded", "numbers_checked", "OutOfRange",
           "SECONDS_MAX", "format_result", "left_out_text", "json_lines", "aligned", "cell",
           "numeric", "pct", "num", "ids_checked"]

CERT_HELP = ("a customer's office certificate (fleet-collector pki issue --office; its "
             "key beside it, .key): query through the running collector as that "
             "customer, seeing only its rows")

#: DuckDB types whose values a table aligns to the right
NUMERIC_TYPES = ("BIGINT", "INTEGER", "DOUBLE", "FLOAT", "HUGEINT", "SMALLINT", "TINYINT",
            "UBIGINT", "DECIMAL")


#: the longest wait or period a command takes, s (a day: more is a typo, and a NaN or
#: an infinity would turn a deadline off or overflow the clock)
SECONDS_MAX = 86400.0


class OutOfRange:
    """A number an option refused (``bounded``): kept in the parsed arguments until
    ``numbers_checked`` turns it into one error line (argparse's own error would print
    the whole usage first)."""

    def __init__(self, text: str, expect: str) -> None:
        self.text, self.expect = text, expect


def bounded(kind: type[int] | type[float], lo: float, hi: float, *, above: bool = False,
            off: float | None = None, what: str = "a number") -> Callable[[str], Any]:
    """An argparse ``type``: ``kind`` from ``lo`` to ``hi`` (above ``lo`` with ``above``),
    or exactly ``off`` (a value that turns a thing off, e.g. 0); NaN, infinities and
    anything else become an OutOfRange that numbers_checked refuses."""
    def n(x: float) -> str:
        return f"{int(x)}" if kind is int else f"{x:g}"
    span = f"above {n(lo)} and at most {n(hi)}" if above else f"from {n(lo)} to {n(hi)}"
    expect = f"{what} {span}" + (f", or {n(off)} (off)" if off is not None else "")

    def parse(text: str) -> Any:
        try:
            v = kind(text)
        except ValueError:
            return OutOfRange(text, expect)
        if v == off:
            return v
        if not math.isfinite(v) or v > hi or v < lo or (above and v == lo):
            return OutOfRange(text, expect)
        return v
    return parse


def numbers_checked(run: Callable[[argparse.Namespace], int]
                    ) -> Callable[[argparse.Namespace], int]:
    """Every option parsed by ``bounded`` in range, before the command does anything
    (else one error line naming the option, exit 2)."""
    def checked(args: argparse.Namespace) -> int:
        for dest, value in vars(args).items():
            if isinstance(value, OutOfRange):
                flag = "--" + dest.replace("_", "-")
                raise UsageError(f"{flag} {value.text!r}: expected {value.expect}")
        return run(args)
    return checked


def office(p: argparse.ArgumentParser, customer: bool = True, timeout: float = 60.0) -> None:
    """The options every office query command shares."""
    p.add_argument("--db", required=True, metavar="FILE", help="fleet database (DuckDB)")
    if customer:
        p.add_argument("--customer", required=True, metavar="ID")
    p.add_argument("--timeout", type=bounded(float, 0, SECONDS_MAX, above=True,
                                             what="seconds"), default=timeout,
                   help="seconds to wait for a running collector")
    p.add_argument("--cert", metavar="PEM", help=CERT_HELP)


def cert_only(args: argparse.Namespace) -> str | None:
    """The customer to check a --cert against (the commands that narrow by customer
    themselves run office-wide otherwise)."""
    return args.customer if args.cert else None


def aligned(header: Sequence[str], rows: Sequence[Sequence[str]],
            right: Sequence[bool] | None = None, rule: bool = False) -> list[str]:
    """Text cells as aligned columns two spaces apart: the header, with ``rule`` a line
    of dashes under it, then the rows; a column of ``right`` is aligned to the right."""
    widths = [max([len(c)] + [len(r[i]) for r in rows]) for i, c in enumerate(header)]
    flush = right or [False] * len(header)

    def line(vals: Sequence[str]) -> str:
        return "  ".join(v.rjust(w) if n else v.ljust(w)
                         for v, w, n in zip(vals, widths, flush, strict=True)).rstrip()
    out = [line(header)]
    if rule:
        out.append("  ".join("-" * w for w in widths))
    return out + [line(r) for r in rows]


def cell(v: Any) -> str:
    """A value as a table shows it: NULL, six significant digits, or its text."""
    return "NULL" if v is None else f"{v:.6g}" if isinstance(v, float) else str(v)


def numeric(types: Sequence[str]) -> list[bool]:
    """Which columns of these DuckDB types a table aligns to the right."""
    return [t.upper() in NUMERIC_TYPES or t.upper().startswith("DECIMAL") for t in types]


def format_result(res: wire.SqlResult, fmt: str, left_out: int | None = None,
                  exact: bool = True) -> str:
    """The rows as JSON Lines, CSV or an aligned table; the table's footer says how many
    rows were left out (``left_out``, at least that many unless ``exact``)."""
    if fmt == "json":
        return "\n".join(json_lines(res.columns, res.rows))
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(res.columns)
        w.writerows(res.rows)
        return buf.getvalue().rstrip("\n")
    out = aligned(res.columns, [[cell(v) for v in r] for r in res.rows], numeric(res.types),
                  rule=True)
    n = len(res.rows)
    if left_out is None:
        left_out, exact = int(res.truncated), not res.truncated
    more = f"; {left_out_text(left_out, exact)}" if left_out else ""
    out.append(f"({n} row{'s' if n != 1 else ''}{more})")
    return "\n".join(out)


def left_out_text(n: int, exact: bool) -> str:
    return f"{'' if exact else 'at least '}{n} more row{'s' if n != 1 or not exact else ''} " \
           "left out"


def json_lines(columns: list[str], rows: list[list[Any]]) -> Iterator[str]:
    for r in rows:
        yield json.dumps(dict(zip(columns, r, strict=True)))


def pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def num(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f}"


def ids_checked(run: Callable[[argparse.Namespace], int]
                ) -> Callable[[argparse.Namespace], int]:
    """Every --customer and --machine of the office commands is an id (shared/ids.py):
    checked before the command does anything (a bad one: one error line, exit 2)."""
    def checked(args: argparse.Namespace) -> int:
        for opt in ("customer", "machine"):
            value = getattr(args, opt, None)
            if value is not None:
                check_id(value, "customer" if opt == "customer" else "machine id")
        return run(args)
    return checked
