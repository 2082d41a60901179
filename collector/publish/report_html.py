"""The usage report's markup: a number in the page with the SQL that gives it, a table
of a view's rows, a chart as inline SVG in a figure, and how each value is printed.

Every number element carries ``data-sql``, ``data-fmt``, ``data-view`` and ``data-col``
(see collector/publish/report.py), so a test can check each against SQL.
"""

from __future__ import annotations

import html
import io
import re
from collections.abc import Callable

from shared import wire

#: how the report runs a query (over a database file, a lake or a served collector)
Query = Callable[[str], wire.SqlResult]


def _fmt(v, spec: str) -> str:
    if v is None:
        return "-"
    if spec == "s":
        return str(v)
    return format(int(v), "d") if spec == "d" else format(float(v), spec)


def _plural(n, word: str) -> str:
    return word if n == 1 else word + "s"


def _q(s: str) -> str:
    """A SQL string literal."""
    return "'" + str(s).replace("'", "''") + "'"


def _attr(s) -> str:
    return html.escape(str(s), quote=True)


def _cell(tag: str, value, spec: str, view: str, col: str, sql: str, **keys) -> str:
    """One number in the page, with where it comes from in its attributes."""
    extra = "".join(f' data-{k}="{_attr(v)}"' for k, v in keys.items())
    return (f'<{tag} data-sql="{_attr(sql)}" data-fmt="{spec}" data-view="{view}"{extra} '
            f'data-col="{col}">{html.escape(_fmt(value, spec))}</{tag}>')


def _svg(fig) -> str:
    """The figure as inline SVG, its text kept as text."""
    import matplotlib.pyplot as plt
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight", metadata={"Date": None})
    plt.close(fig)
    svg = buf.getvalue()
    svg = svg[svg.index("<svg"):]                       # no XML prolog inside HTML
    return re.sub(r'<svg ([^>]*?)width="([\d.]+)pt" height="([\d.]+)pt"',
                  r'<svg \1width="\2pt" height="\3pt" style="max-width:100%;height:auto"',
                  svg, count=1)


def _figure(svg: str, caption: str, **data) -> str:
    extra = "".join(f' data-{k}="{_attr(v)}"' for k, v in data.items())
    return f'<figure{extra}>{svg}<figcaption>{caption}</figcaption></figure>'


def _table(view: str, key: str, key_label: str, rows: list[dict], cols, esc: str) -> str:
    head = "".join(f"<th>{html.escape(label)}</th>" for _, label, _ in cols)
    body = []
    for r in rows:
        k = str(r[key])
        cells = "".join(
            _cell("td", r.get(c), spec, view, c,
                  f"SELECT {c} FROM {view} WHERE customer_id = '{esc}' AND {key} = {_q(k)}",
                  key=k) for c, _, spec in cols)
        body.append(f"<tr><th>{html.escape(k)}</th>{cells}</tr>")
    return (f"<table><tr><th>{html.escape(key_label)}</th>{head}</tr>"
            f"{''.join(body)}</table>")
