"""``fleet-collector report``: a self-contained HTML usage report for one customer.

Every number comes from a documented view and is tagged with it in the HTML
(``data-view``, ``data-col``), so it can be traced and tested against SQL. Plots are
matplotlib PNGs embedded as data URIs: the report is one file.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

from collector.match import load_catalog, match, rows_of
from shared import wire

__all__ = ["build_report"]

Query = Callable[[str], wire.SqlResult]

MACHINE_COLS = [("operating_h", "operating h", ".1f"), ("short_share", "short", ".0%"),
                ("long_share", "long", ".0%"), ("cleaning_share", "cleaning", ".0%"),
                ("idle_share", "idle", ".0%"), ("loads_per_h", "loads/h", ".1f"),
                ("load_mean", "bucket t", ".2f"), ("fill_mean", "fill", ".0%"),
                ("tonnes_per_h", "t/h", ".1f"), ("tonnes_per_l", "t/l", ".1f"),
                ("fuel_per_h", "l/h", ".1f"), ("carry_m_median", "carry m", ".0f")]
OPERATOR_COLS = [("loads", "loads", "d"), ("tonnes", "tonnes", ".1f"),
                 ("tonnes_per_cycle_h", "t per cycle-hour", ".1f"),
                 ("tonnes_per_l", "t/l", ".1f"), ("load_mean", "bucket t", ".2f")]
KIND_COLORS = {"short_loading": "#4c72b0", "long_loading": "#55a868", "cleaning": "#c44e52",
               "dormant": "#8c8c8c", "unspecified": "#dddddd"}


def _fmt(v, spec: str) -> str:
    if v is None:
        return "-"
    return format(int(v), "d") if spec == "d" else format(float(v), spec)


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _table(view: str, key: str, rows: list[dict], cols) -> str:
    head = "".join(f"<th>{html.escape(label)}</th>" for _, label, _ in cols)
    body = []
    for r in rows:
        cells = "".join(
            f'<td data-view="{view}" data-key="{html.escape(str(r[key]))}" data-col="{c}">'
            f"{_fmt(r.get(c), spec)}</td>" for c, _, spec in cols)
        body.append(f"<tr><th>{html.escape(str(r[key]))}</th>{cells}</tr>")
    return f"<table><tr><th>{key}</th>{head}</tr>{''.join(body)}</table>"


RECON_COLS = [("trucks", "trucks", "d"), ("matched", "matched", "d"),
              ("outliers", "outliers", "d"), ("estimated_t", "estimated t", ".1f"),
              ("ticketed_t", "ticketed t", ".1f"), ("ratio", "ticket/estimate", ".3f"),
              ("reconciled_t", "reconciled t", ".1f")]


def _weighbridge(query: Query, esc: str, plt) -> str:
    """The weighbridge section: per machine the rolling ratio ticket/estimate over time
    with the flag's band (machine_drift), the daily reconciliation table
    (machine_reconciliation) and the unmatched counts; empty without tickets."""
    from collector.tickets import BAND, DRIFT_WINDOW, MIN_TRUCKS
    try:
        drift = rows_of(query(f"SELECT machine_id, weighed_at, n, ratio, flag FROM "
                              f"machine_drift WHERE customer_id = '{esc}' "
                              "ORDER BY machine_id, weighed_at, ticket_id"))
        days = rows_of(query(f"SELECT * FROM machine_reconciliation WHERE customer_id = "
                             f"'{esc}' ORDER BY machine_id, day"))
        lost = rows_of(query(
            f"SELECT (SELECT count(*) FROM unmatched_tickets WHERE customer_id = '{esc}') AS "
            f"tickets, (SELECT count(*) FROM unmatched_trucks WHERE customer_id = '{esc}') "
            "AS trucks"))[0]
    except ValueError:                   # a collector of an older release: no such views
        return ""
    if not drift and not any(d["matched"] for d in days):
        return ""
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for m in sorted({d["machine_id"] for d in drift}):
        pts = [d for d in drift if d["machine_id"] == m and d["n"] >= MIN_TRUCKS]
        if not pts:
            continue
        x = [datetime.fromisoformat(str(d["weighed_at"])) for d in pts]
        line, = ax.plot(x, [d["ratio"] for d in pts], lw=1.2, label=m)
        fx = [t for t, d in zip(x, pts, strict=True) if d["flag"]]
        ax.plot(fx, [d["ratio"] for d in pts if d["flag"]], "x", color=line.get_color())
    for y in (1 - BAND, 1 + BAND):
        ax.axhline(y, color="k", lw=0.8, ls=":")
    ax.axhline(1.0, color="k", lw=0.5)
    ax.set_ylabel(f"ticket / estimate, last {DRIFT_WINDOW} trucks")
    ax.set_xlabel(f"weighed at, UTC (machine_drift); dotted: the flag's band +-{BAND:.0%}; "
                  "x: flagged")
    ax.tick_params(axis="x", rotation=30, labelsize=7)
    ax.legend(fontsize=7)
    png = _png(fig)
    head = "".join(f"<th>{html.escape(label)}</th>" for _, label, _ in RECON_COLS)
    body = []
    for d in days:
        m, day = html.escape(str(d["machine_id"])), html.escape(str(d["day"]))
        cells = "".join(f'<td data-view="machine_reconciliation" data-machine="{m}" '
                        f'data-day="{day}" data-col="{c}">{_fmt(d.get(c), spec)}</td>'
                        for c, _, spec in RECON_COLS)
        flag = "<b>recalibrate</b>" if d["flag"] else "ok" if d["used"] >= MIN_TRUCKS else \
            f"fewer than {MIN_TRUCKS} trucks"
        body.append(f"<tr><th>{m}</th><th>{day}</th>{cells}<td>{flag}</td></tr>")
    table = (f"<table><tr><th>machine</th><th>day</th>{head}<th>flag</th></tr>"
             f"{''.join(body)}</table>")
    return f"""<h2>Weighbridge reconciliation</h2>
<p class="note">Scale tickets matched to truck loads: the ratio of ticketed to estimated
tonnes per machine. A machine whose ratio leaves +-{BAND:.0%} over at least {MIN_TRUCKS}
matched trucks is flagged: recalibrate its load model, and read its reconciled tonnage
(estimated x ratio) until then. Unmatched: {_fmt(lost['tickets'], 'd')} tickets
(unmatched_tickets), {_fmt(lost['trucks'], 'd')} trucks (unmatched_trucks).</p>
<img src="{png}" alt="ticket/estimate ratio per machine over time">{table}"""


def build_report(query: Query, customer: str, out: str | Path,
                 catalog_path: str | None = None) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    esc = customer.replace("'", "''")
    machines = rows_of(query(f"SELECT * FROM machine_profile WHERE customer_id = '{esc}' "
                           "ORDER BY machine_id"))
    if not machines:
        raise ValueError(f"no cycles of customer {customer!r}")
    cust = rows_of(query(f"SELECT * FROM customer_profile WHERE customer_id = '{esc}'"))[0]
    operators = rows_of(query(f"SELECT * FROM operator_profile WHERE customer_id = '{esc}' "
                            "ORDER BY operator"))
    rhist = rows_of(query(f"SELECT * FROM r_histogram WHERE customer_id = '{esc}'"))
    loads = rows_of(query(f"SELECT machine_id, load FROM cycle_facts WHERE customer_id = '{esc}'"
                        " AND is_loading AND load IS NOT NULL"))
    daily = rows_of(query(f"SELECT day, sum(tonnes) AS tonnes, sum(hours) AS hours FROM "
                        f"machine_day WHERE customer_id = '{esc}' GROUP BY day ORDER BY day"))
    trucks = rows_of(query(f"SELECT count(*) AS trucks, avg(buckets) AS buckets, avg(tonnes) AS "
                         f"tonnes, stddev_samp(tonnes) AS tonnes_sd, avg(loading_min) AS "
                         f"loading_min FROM truck_loads WHERE customer_id = '{esc}'"))[0]
    _, recs = match(query, load_catalog(catalog_path), customer)
    weighbridge = _weighbridge(query, esc, plt)

    # time share per kind (figure 14), per machine
    fig, ax = plt.subplots(figsize=(7, 0.5 + 0.45 * len(machines)))
    left = [0.0] * len(machines)
    names = [m["machine_id"] for m in machines]
    for kind, col in (("short_loading", "short_loading_h"), ("long_loading", "long_loading_h"),
                      ("cleaning", "cleaning_h"), ("dormant", "dormant_h"),
                      ("unspecified", "unspecified_h")):
        share = [(m[col] or 0) / m["operating_h"] if m["operating_h"] else 0 for m in machines]
        ax.barh(names, share, left=left, color=KIND_COLORS[kind], label=kind)
        left = [a + b for a, b in zip(left, share, strict=True)]
    ax.set_xlim(0, 1)
    ax.set_xlabel("share of operating time (machine_profile)")
    ax.legend(ncol=5, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.35))
    share_png = _png(fig)

    fig, axs = plt.subplots(1, 2, figsize=(10, 3.2))
    for m in names:
        hs = [h for h in rhist if h["machine_id"] == m]
        axs[0].bar([h["r_from_m"] + 2.5 for h in hs], [h["cycles"] for h in hs], width=5,
                   alpha=0.6, label=m)
        axs[1].hist([x["load"] for x in loads if x["machine_id"] == m], bins=20, alpha=0.6,
                    label=m)
    axs[0].axvline(30, color="k", lw=0.8, ls=":")   # psi: short | long
    axs[0].set_xlabel("loaded distance r, m, 5 m bins (r_histogram); dotted: psi")
    axs[0].set_ylabel("loading cycles")
    axs[1].set_xlabel("bucket load, t (cycle_facts)")
    for a in axs:
        a.legend(fontsize=7)
    dist_png = _png(fig)

    fig, ax = plt.subplots(figsize=(7, 2.8))
    ax.plot([str(d["day"]) for d in daily],
            [d["tonnes"] / d["hours"] if d["hours"] else 0 for d in daily], marker="o")
    ax.set_ylabel("t/h (machine_day)")
    ax.tick_params(axis="x", rotation=30, labelsize=7)
    daily_png = _png(fig)

    rec_html = "".join(
        f"<li><b>{html.escape(r.machine_id)}</b>: {html.escape(r.explanation())}</li>"
        for r in recs) or "<li>no option of the catalog stands out</li>"
    summary = _table("customer_profile", "customer_id", [cust],
                     [("machines", "machines", "d"), ("operating_h", "operating h", ".1f"),
                      ("tonnes", "tonnes", ".1f"), ("tonnes_per_h", "t/h", ".1f"),
                      ("tonnes_per_l", "t/l", ".1f"), ("idle_share", "idle", ".0%")])
    truck = (f"<p>{_fmt(trucks['trucks'], 'd')} truck loads (truck_loads): "
             f"{_fmt(trucks['buckets'], '.1f')} buckets and {_fmt(trucks['tonnes'], '.1f')} t "
             f"per truck (spread {_fmt(trucks['tonnes_sd'], '.1f')} t), "
             f"{_fmt(trucks['loading_min'], '.1f')} min loading each.</p>")
    made = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    page = f"""<!doctype html><html><head><meta charset="utf-8">
<title>Usage report: {html.escape(customer)}</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto;color:#222}}
table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #ccc;padding:3px 8px;
text-align:right}}th{{background:#f4f4f4}}h2{{border-bottom:1px solid #ddd}}
.note{{color:#666;font-size:90%}}</style></head><body>
<h1>Usage report: {html.escape(customer)}</h1>
<p class="note">Made {made} from the fleet database. Each figure names the view it comes
from (README, "Usage profiles"); operating time is what the machines measured (ignition
on), or first to last cycle of a day an older agent reported.</p>
<h2>Fleet</h2>{summary}{truck}
<h2>Time per activity</h2><img src="{share_png}" alt="time share per kind">
<h2>Machines</h2>{_table("machine_profile", "machine_id", machines, MACHINE_COLS)}
<h2>Loaded distance and bucket load</h2><img src="{dist_png}" alt="r and load histograms">
<h2>Operators</h2>{_table("operator_profile", "operator", operators, OPERATOR_COLS)}
<h2>Daily productivity</h2><img src="{daily_png}" alt="tonnes per hour per day">
{weighbridge}
<h2>Configuration recommendations</h2><ul>{rec_html}</ul>
</body></html>"""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path
