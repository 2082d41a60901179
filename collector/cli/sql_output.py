"""How ``fleet-collector sql`` prints a query's rows, in the modes of the duckdb CLI:
an aligned table (fitted to the terminal's width when it prints on one), one
``column = value`` line per cell (line), CSV, JSON Lines and a Markdown table.

CSV, JSON Lines and line mode stream: every row, in bounded memory. The table and
Markdown hold at most the table's cap (TABLE_ROWS unless --max-rows says otherwise).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from typing import Any, TextIO

from collector.cli.common import aligned, cell, json_lines, left_out_text, numeric

__all__ = ["MODES", "STREAMED", "print_rows", "fit_table"]

#: the modes, as `--mode` and `.mode` name them
MODES = ("table", "line", "csv", "json", "markdown")
#: the modes that print every row as it comes (no cap unless --max-rows)
STREAMED = frozenset({"line", "csv", "json"})
#: the narrowest a cell is cut to before columns are left out
_MIN_CELL = 6


def _cut(text: str, width: int) -> str:
    return text if len(text) <= width else text[:max(width - 1, 0)] + "…"


def fit_table(columns: Sequence[str], rows: Sequence[Sequence[str]],
              right: Sequence[bool], width: int | None) -> tuple[list[str], int]:
    """The aligned table within ``width`` characters (None: as wide as it is): the
    widest cells cut (ending in …) down to a few characters, then the columns that
    still do not fit left out from the right, a … column in their place. Returns the
    lines and how many columns were shown."""
    widths = [max([len(c)] + [len(r[i]) for r in rows]) for i, c in enumerate(columns)]

    def total(ws: Sequence[int]) -> int:
        return sum(ws) + 2 * (len(ws) - 1) if ws else 0
    if width is None or total(widths) <= width:
        return aligned(columns, rows, right, rule=True), len(columns)
    ws = list(widths)
    while total(ws) > width:        # the widest down to the next width, then both ...
        i = max(range(len(ws)), key=ws.__getitem__)
        if ws[i] <= _MIN_CELL:
            break
        floor = max([_MIN_CELL] + [w for w in ws if w < ws[i]])
        ws[i] = max(floor, ws[i] - (total(ws) - width))
    shown = len(ws)
    while total(ws[:shown]) > width or (shown < len(ws) and total(ws[:shown]) + 3 > width):
        shown -= 1                  # ... then columns left out, a … column for them
        if shown == 1:
            break
    more = shown < len(columns)
    head = [_cut(c, w) for c, w in zip(columns[:shown], ws, strict=False)]
    body = [[_cut(r[i], ws[i]) for i in range(shown)] for r in rows]
    flush = list(right[:shown])
    if more:
        head, flush = head + ["…"], flush + [False]
        body = [b + ["…"] for b in body]
    return aligned(head, body, flush, rule=True), shown


def _markdown(columns: Sequence[str], rows: Sequence[Sequence[str]],
              right: Sequence[bool]) -> list[str]:
    def esc(s: str) -> str:
        return s.replace("|", "\\|").replace("\n", " ")
    out = ["| " + " | ".join(esc(c) for c in columns) + " |",
           "| " + " | ".join("---:" if r else "---" for r in right) + " |"]
    return out + ["| " + " | ".join(esc(v) for v in row) + " |" for row in rows]


def print_rows(rows: Any, mode: str, out: TextIO, width: int | None = None) -> None:
    """Print ``rows`` (collector.query.rows.Rows or the remote twin) in ``mode``; the
    table's and Markdown's footer says how many rows there were and how many were left
    out or columns not shown."""
    if mode == "csv":
        w = csv.writer(out, lineterminator="\n")
        w.writerow(rows.columns)
        for part in rows.chunks():
            w.writerows(part)
        return
    if mode == "json":
        for part in rows.chunks():
            out.write("".join(line + "\n" for line in json_lines(rows.columns, part)))
        return
    if mode == "line":
        pad = max((len(c) for c in rows.columns), default=0)
        first = True
        for part in rows.chunks():
            for r in part:
                out.write(("" if first else "\n") + "".join(
                    f"{c.rjust(pad)} = {cell(v)}\n" for c, v in zip(rows.columns, r,
                                                                  strict=True)))
                first = False
        return
    cells = [[cell(v) for v in r] for part in rows.chunks() for r in part]
    right = numeric(rows.types)
    n = len(cells)
    foot = f"{n} row{'s' if n != 1 else ''}"
    if rows.left_out:
        foot += f"; {left_out_text(rows.left_out, rows.exact)}"
    if mode == "markdown":
        lines = _markdown(rows.columns, cells, right) + ["", f"({foot})"]
    else:
        lines, shown = fit_table(rows.columns, cells, right, width)
        if shown < len(rows.columns):
            foot += f"; {shown} of {len(rows.columns)} columns shown (.mode line or " \
                    "--mode line shows them all)"
        lines.append(f"({foot})")
    out.write("\n".join(lines) + "\n")
