"""``fleet-collector report``: a self-contained HTML usage report for one customer.

Written for the customer's fleet manager, who reads it without the README: the period
it covers, plain-language labels, a glossary, charts over each machine's local days
and with the same bins for every machine, and what each recommendation rests on.

Every number stays traceable in the markup, never in the visible text: the element
holding it carries ``data-view`` and ``data-col`` (the view and column), and
``data-sql`` with ``data-fmt``, the query that gives the value and how it is printed,
so a test can check each against SQL. Charts are inline SVG (matplotlib, text kept as
text): the report is one file, and a browser, a search or a test reads the charts'
labels as text.
"""

from __future__ import annotations

import html
import json
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo

from collector.publish.report_html import Query, _cell, _figure, _plural, _q, _svg, _table
from collector.usage.match import Condition, Recommendation, load_catalog, match, rows_of
from collector.usage.tickets import BAND, DRIFT_WINDOW, MIN_TRUCKS, OUTLIER, recalibration
from shared.profile import IdentifierParams

__all__ = ["build_report", "SECTIONS", "load_bins"]

#: m: the identifier's default split of loading cycles into short and long (psi)
LONG_DISTANCE = IdentifierParams().long_distance
#: t: bin widths the load histogram chooses from (exact in binary, so a load on an edge
#: falls in the same bin in SQL and here)
LOAD_STEPS = (0.25, 0.5, 1.0, 2.0, 5.0, 10.0)
#: at most this many load bins
MAX_BINS = 30

#: (section id, heading) in page order; the browser check shoots each
SECTIONS = [("period", "Period covered"), ("reading", "How to read this report"),
            ("fleet", "Fleet summary"), ("activity", "Time per activity"),
            ("machines", "Machines"), ("distributions", "Loaded distance and bucket load"),
            ("operators", "Operators"), ("daily", "Daily productivity"),
            ("weighbridge", "Weighbridge reconciliation"),
            ("recommendations", "Configuration recommendations")]

MACHINE_COLS = [("operating_h", "hours of operation", ".1f"),
                ("short_share", "short loading", ".0%"),
                ("long_share", "long loading", ".0%"), ("cleaning_share", "cleaning", ".0%"),
                ("idle_share", "idle", ".0%"), ("loads_per_h", "buckets per hour", ".1f"),
                ("load_mean", "mean bucket load, t", ".2f"),
                ("fill_mean", "mean bucket fill", ".0%"),
                ("tonnes_per_h", "tonnes per hour", ".1f"),
                ("tonnes_per_l", "tonnes per litre of fuel", ".1f"),
                ("fuel_per_h", "fuel, litres per hour", ".1f"),
                ("carry_m_median", "median carry distance, m", ".0f")]
OPERATOR_COLS = [("loads", "buckets", "d"), ("tonnes", "tonnes", ".1f"),
                 ("tonnes_per_cycle_h", "tonnes per hour of work", ".1f"),
                 ("tonnes_per_l", "tonnes per litre of fuel", ".1f"),
                 ("load_mean", "mean bucket load, t", ".2f")]
FLEET_COLS = [("machines", "machines", "d"), ("operating_h", "hours of operation", ".1f"),
              ("tonnes", "tonnes moved", ".1f"), ("tonnes_per_h", "tonnes per hour", ".1f"),
              ("tonnes_per_l", "tonnes per litre of fuel", ".1f"),
              ("idle_share", "idle", ".0%")]
RECON_COLS = [("trucks", "trucks", "d"), ("matched", "matched to a ticket", "d"),
              ("outliers", "left out as outliers", "d"),
              ("estimated_t", "estimated t", ".1f"), ("ticketed_t", "ticketed t", ".1f"),
              ("ratio", "weighed / estimated", ".3f"), ("reconciled_t", "reconciled t", ".1f")]
#: activity: (the machine_profile column of its hours, label, colour)
ACTIVITIES = [("short_loading_h", "short loading", "#4c72b0"),
              ("long_loading_h", "long loading (load & carry)", "#55a868"),
              ("cleaning_h", "cleaning", "#c44e52"), ("dormant_h", "idle", "#8c8c8c"),
              ("unspecified_h", "no work cycle recognised", "#dddddd")]
#: s: the drift plot's line breaks where no truck was weighed for longer
GAP_S = 3600
#: the figures that rest on the bucket-load estimate (the weighbridge checks it)
LOAD_FIGURES = {"load_mean", "load_p10", "load_p90", "fill_mean", "tonnes_per_h",
                "tonnes_per_l"}
_OP_WORDS = {">=": "{} or more", "<=": "{} or less", ">": "more than {}", "<": "less than {}"}



def load_bins(lo: float, hi: float) -> tuple[float, float, int]:
    """(width, first edge, bins) of the load histogram over loads in [lo, hi]: the
    smallest width of LOAD_STEPS giving at most MAX_BINS bins; the last edge lies above
    ``hi``, so every load falls in a bin floor((load - first) / width)."""
    lo = min(lo, 0.0)
    for w in LOAD_STEPS:
        first = math.floor(lo / w) * w
        n = math.floor((hi - first) / w) + 1
        if n <= MAX_BINS:
            return w, first, n
    w = LOAD_STEPS[-1] * math.ceil((hi - lo) / (MAX_BINS * LOAD_STEPS[-1]))
    first = math.floor(lo / w) * w
    return w, first, math.floor((hi - first) / w) + 1


def _zones(query: Query, esc: str) -> dict[str, str]:
    try:
        rows = rows_of(query(f"SELECT machine_id, coalesce(tz, 'UTC') AS tz FROM machines "
                             f"WHERE customer_id = '{esc}'"))
    except ValueError:                   # a file from before time zones: all UTC
        return {}
    return {r["machine_id"]: r["tz"] for r in rows}


def _weighbridge(query: Query, esc: str, plt, zones: dict[str, str]) -> str:
    """The weighbridge section: per machine the rolling ratio ticket/estimate over time
    with the flag's band (machine_drift), the daily reconciliation table
    (machine_reconciliation) and the unmatched counts; empty without tickets."""
    try:
        drift = rows_of(query(f"SELECT machine_id, weighed_at, n, ratio, flag FROM "
                              f"machine_drift WHERE customer_id = '{esc}' "
                              "ORDER BY machine_id, weighed_at, ticket_id"))
        days = rows_of(query(f"SELECT * FROM machine_reconciliation WHERE customer_id = "
                             f"'{esc}' ORDER BY machine_id, day"))
        lost_sql = {
            "tickets": f"SELECT count(*) AS n FROM unmatched_tickets WHERE customer_id = '{esc}'",
            "trucks": f"SELECT count(*) AS n FROM unmatched_trucks WHERE customer_id = '{esc}'"}
        lost = {k: rows_of(query(s))[0] for k, s in lost_sql.items()}
    except ValueError:                   # a collector of an older release: no such views
        return ""
    if not drift and not any(d["matched"] for d in days):
        return ""
    # the instants in the machines' zone where they share one, else in UTC
    zone_names = {zones.get(m, "UTC") for m in {d["machine_id"] for d in drift}} or {"UTC"}
    zone = zone_names.pop() if len(zone_names) == 1 else "UTC"
    tz = ZoneInfo(zone)
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for m in sorted({d["machine_id"] for d in drift}):
        pts = [d for d in drift if d["machine_id"] == m and d["n"] >= MIN_TRUCKS]
        if not pts:
            continue
        x = [datetime.fromisoformat(str(d["weighed_at"])).astimezone(tz) for d in pts]
        lx, ly = [], []                  # the line broken where no truck was weighed
        for i, (t, d) in enumerate(zip(x, pts, strict=True)):
            if i and (t - x[i - 1]).total_seconds() > GAP_S:
                lx.append(t)
                ly.append(float("nan"))
            lx.append(t)
            ly.append(d["ratio"])
        line, = ax.plot(lx, ly, lw=1.2, label=m)
        fx = [t for t, d in zip(x, pts, strict=True) if d["flag"]]
        if fx:
            ax.plot(fx, [d["ratio"] for d in pts if d["flag"]], "x", color=line.get_color(),
                    label=f"{m}: outside the band, recalibrate")
    for i, y in enumerate((1 - BAND, 1 + BAND)):
        ax.axhline(y, color="k", lw=0.8, ls=":",
                   label=f"band: estimate within \u00b1{BAND:.0%} of the scale" if i else None)
    ax.axhline(1.0, color="k", lw=0.5)
    ax.set_ylabel(f"weighed / estimated,\nlast {DRIFT_WINDOW} trucks")
    ax.set_xlabel(f"time weighed ({zone})")
    import matplotlib.dates as mdates
    ax.xaxis.set_major_formatter(mdates.DateFormatter("%Y-%m-%d %H:%M", tz=tz))
    ax.tick_params(axis="x", rotation=30, labelsize=7)
    ax.legend(fontsize=7)
    svg = _svg(fig)
    head = "".join(f"<th>{html.escape(label)}</th>" for _, label, _ in RECON_COLS)
    body = []
    for d in days:
        m, day = str(d["machine_id"]), str(d["day"])
        cells = "".join(_cell("td", d.get(c), spec, "machine_reconciliation", c,
                              f"SELECT {c} FROM machine_reconciliation WHERE customer_id = "
                              f"'{esc}' AND machine_id = {_q(m)} AND day = DATE {_q(day)}",
                              machine=m, day=day)
                        for c, _, spec in RECON_COLS)
        flag = "<b>recalibrate</b>" if d["flag"] else "ok" if d["used"] >= MIN_TRUCKS else \
            f"fewer than {MIN_TRUCKS} trucks to judge"
        body.append(f"<tr><th>{html.escape(m)}</th><th>{html.escape(day)}</th>{cells}"
                    f"<td>{flag}</td></tr>")
    table = (f"<table><tr><th>machine</th><th>day</th>{head}<th>load estimate</th></tr>"
             f"{''.join(body)}</table>")
    lost_t = _cell("span", lost["tickets"]["n"], "d", "unmatched_tickets",
                   "count", lost_sql["tickets"])
    lost_k = _cell("span", lost["trucks"]["n"], "d", "unmatched_trucks",
                   "count", lost_sql["trucks"])
    caption = (f"The ratio of weighed (scale ticket) to estimated tonnes over each "
               f"machine's last {DRIFT_WINDOW} matched trucks, after each ticket. Dotted: "
               f"the band of \u00b1{BAND:.0%}; a cross: the machine is outside it.")
    return f"""<section id="weighbridge"><h2>Weighbridge reconciliation</h2>
<p>Each scale ticket is matched to the truck the machine loaded just before it was
weighed. The ratio of weighed to estimated tonnes shows how well a machine's bucket-load
estimate holds. A machine whose ratio leaves \u00b1{BAND:.0%} over at least {MIN_TRUCKS}
matched trucks is flagged: its load estimate should be recalibrated, and until then
its reconciled tonnage (the estimate times the ratio) is the one to read. A truck
whose own ratio is more than {OUTLIER:.0%} off the machine's median of the day is left
out as an outlier (a truck split or merged, a missed bucket). Not matched: {lost_t}
tickets and {lost_k} trucks loaded while the tickets were weighed.</p>
{_figure(svg, caption, view="machine_drift", col="ratio")}
<p>Per machine and day (the machine's local day of the truck's first bucket):</p>
{table}</section>"""


def _condition_text(c: Condition, value, view_sql: str) -> str:
    """'long loading 100% of loading time (it suits 40% or more)', the value tagged."""
    shown = _cell("span", value, c.format, "machine_profile", c.figure, view_sql)
    limit = _OP_WORDS[c.op].format(format(float(c.value), c.format) + c.unit)
    return f"{html.escape(c.label)} {shown}{html.escape(c.unit)} (suits {html.escape(limit)})"


def _recommendations(recs: list[Recommendation], names: list[str], esc: str,
                     drift: dict[str, dict]) -> str:
    out = []
    for m in names:
        mine = [r for r in recs if r.machine_id == m]
        items = []
        for r in mine:
            facts = " and ".join(
                _condition_text(c, r.figures.get(c.figure),
                                f"SELECT {c.figure} FROM machine_profile WHERE customer_id = "
                                f"'{esc}' AND machine_id = {_q(m)}")
                for c in r.option.conditions)
            warn = ""
            state = drift.get(m, {})
            if state.get("flag") and state.get("ratio") and any(
                    c.figure in LOAD_FIGURES for c in r.option.conditions):
                off = 100 * (float(state["ratio"]) - 1)
                warn = (f" <b>Check first:</b> this rests on the bucket-load estimate, and "
                        f"the weighbridge's tickets weigh {abs(off):.1f}% "
                        f"{'less' if off < 0 else 'more'} than it over this machine's last "
                        f"{state['n']} matched trucks: recalibrate the load estimate, then "
                        f"look again (see Weighbridge reconciliation).")
            why = html.escape(r.option.why)
            items.append(f"<li><b>{html.escape(r.option.name)}</b>"
                         f"{': ' + why if why else ''}.<br>"
                         f"<span class=\"basis\">Based on this machine's figures over the "
                         f"period: {facts}.{warn}</span></li>")
        body = f"<ol>{''.join(items)}</ol>" if items else \
            "<p>No option of the catalog stands out for how this machine is used.</p>"
        out.append(f"<h3>{html.escape(m)}</h3>{body}")
    return "".join(out)


def _machines_section(query: Query, esc: str, machines: list[dict[str, Any]],
                      zones: dict[str, str]) -> str:
    """The Machines section: the registry and each machine's figures."""
    # -- machines -----------------------------------------------------------------------
    spans = {r["machine_id"]: r for r in rows_of(query(
        "SELECT machine_id, CAST(min(day) AS VARCHAR) AS first_day, CAST(max(day) AS VARCHAR)"
        f" AS last_day FROM machine_day WHERE customer_id = '{esc}' GROUP BY machine_id"))}
    mrows = []
    for m in machines:
        k = m["machine_id"]
        where = f"WHERE customer_id = '{esc}' AND machine_id = {_q(k)}"
        mrows.append(
            f"<tr><th>{html.escape(k)}</th><td>{html.escape(str(m.get('model') or '-'))}</td>"
            + _cell("td", m.get("max_load"), ".1f", "machine_profile", "max_load",
                    f"SELECT max_load FROM machine_profile {where}", machine=k)
            + f"<td>{html.escape(zones.get(k, 'UTC'))}</td>"
            + _cell("td", spans[k]["first_day"], "s", "machine_day", "day",
                    f"SELECT CAST(min(day) AS VARCHAR) FROM machine_day {where}", machine=k)
            + _cell("td", spans[k]["last_day"], "s", "machine_day", "day",
                    f"SELECT CAST(max(day) AS VARCHAR) FROM machine_day {where}", machine=k)
            + "</tr>")
    registry = ("<table><tr><th>machine</th><th>model</th><th>rated payload, t</th>"
                "<th>time zone</th><th>first day</th><th>last day</th></tr>"
                + "".join(mrows) + "</table>")
    figures = _table("machine_profile", "machine_id", "machine", machines, MACHINE_COLS, esc)
    machines_html = (f'<section id="machines"><h2>Machines</h2>{registry}{figures}'
                     f'<p class="note">Short and long loading, cleaning and idle: shares of '
                     f'hours of operation. Median carry distance: of the long loading '
                     f'cycles.</p></section>')
    return machines_html


def _distance_hist(ax: Any, names: list[str], rhist: list[dict[str, Any]],
                   psi: str) -> dict[str, dict[str, Any]]:
    """The loaded distance histogram in 5 m bins, per machine; the bins drawn."""
    r_drawn: dict[str, dict[str, Any]] = {}
    r_bins = sorted({float(h["r_from_m"]) for h in rhist})
    if r_bins:
        edges = [r_bins[0] + 5 * i for i in range(int((r_bins[-1] - r_bins[0]) / 5) + 2)]
        for m in names:
            got = {float(h["r_from_m"]): h["cycles"] for h in rhist if h["machine_id"] == m}
            counts = [got.get(e, 0) for e in edges[:-1]]
            if any(counts):
                ax.stairs(counts, edges, label=m, lw=1.5)
                r_drawn[m] = {"edges": edges, "counts": counts}
        ax.axvline(LONG_DISTANCE, color="k", lw=0.8, ls=":")
        ax.annotate(f"{psi}: short | long loading", (LONG_DISTANCE, 1), xycoords=(
            "data", "axes fraction"), xytext=(3, -10), textcoords="offset points", fontsize=7)
    return r_drawn


def _load_hist(ax: Any, query: Query, esc: str, machines: list[dict[str, Any]],
               names: list[str]) -> dict[str, Any]:
    """The bucket load histogram, the same bins for every machine, each machine's rated
    payload dotted; the figure's data attributes (bins and counts)."""
    lim = rows_of(query(f"SELECT min(load) AS lo, max(load) AS hi FROM cycle_facts WHERE "
                        f"customer_id = '{esc}' AND is_loading AND load IS NOT NULL"))[0]
    rated = max((m["max_load"] or 0) for m in machines)
    bins_attr: dict[str, Any] = {}
    drawn: dict[str, dict] = {}        # per machine the bins drawn, for a test to read
    if lim["hi"] is not None:
        w, lo, n = load_bins(float(lim["lo"]), max(float(lim["hi"]), rated))
        lsql = (f"SELECT machine_id, CAST(floor((load - {lo!r}) / {w!r}) AS INTEGER) AS bin, "
                f"count(*) AS cycles FROM cycle_facts WHERE customer_id = '{esc}' AND "
                f"is_loading AND load IS NOT NULL GROUP BY ALL ORDER BY ALL")
        lh = rows_of(query(lsql))
        edges = [lo + w * i for i in range(n + 1)]
        for m in names:
            counts = [0] * n
            for h in lh:
                if h["machine_id"] == m:
                    counts[h["bin"]] = h["cycles"]
            if any(counts):
                ax.stairs(counts, edges, label=m, lw=1.5)
                drawn[m] = {"edges": [round(e, 6) for e in edges], "counts": counts}
        for mach in machines:          # each machine's rated payload, in its colour
            line = [a for a in ax.patches if a.get_label() == mach["machine_id"]]
            if mach["max_load"] and line:
                ax.axvline(mach["max_load"], color=line[0].get_edgecolor(), lw=0.8,
                           ls=":", label=f"{mach['machine_id']}: rated payload "
                           f"{mach['max_load']:g} t")
        ax.set_xlabel(f"bucket load, t ({w:g} t bins)")
        bins_attr = {"bin-width": f"{w:g}", "first-edge": f"{lo:g}", "bins": n,
                     "counts-sql": lsql, "drawn": json.dumps(drawn)}
    return bins_attr


def _distributions(query: Query, esc: str, machines: list[dict[str, Any]], names: list[str],
                   rhist: list[dict[str, Any]], plt: Any) -> str:
    """Loaded distance and bucket load histograms, the same bins for every machine."""
    psi = f"{LONG_DISTANCE:.0f} m"
    # -- distributions: the same bins for every machine -----------------------------------
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.4))
    r_drawn = _distance_hist(axs[0], names, rhist, psi)
    axs[0].set_xlabel("distance driven with the filled bucket, m (5 m bins)")
    axs[0].set_ylabel("loading cycles")
    bins_attr = _load_hist(axs[1], query, esc, machines, names)
    bins_attr["r-drawn"] = json.dumps(r_drawn)
    axs[1].set_ylabel("loading cycles")
    for a in axs:
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7)
    caption = (f"Left: how far each loading cycle carried the filled bucket, from the pile "
               f"to where it was emptied; at most {psi} (the dotted line) counts as short "
               f"loading (truck loading), more as long loading (load &amp; carry). Right: the "
               f"estimated load of each bucket; dotted: each machine's rated payload. Both "
               f"charts use the same bins for every machine.")
    distributions = ('<section id="distributions"><h2>Loaded distance and bucket load</h2>'
                     + _figure(_svg(fig), caption, view="r_histogram cycle_facts",
                               col="r_from_m cycles load", **bins_attr)
                     + "</section>")
    return distributions


def _daily(daily: list[dict[str, Any]], names: list[str], esc: str, zone_text: str,
           plt: Any) -> str:
    """Daily productivity over each machine's local days."""
    # -- daily productivity over each machine's local days -------------------------------
    day_list = sorted({str(d["day"]) for d in daily})
    fig, ax = plt.subplots(figsize=(max(6.0, min(12.0, 2 + 0.35 * len(day_list) *
                                                 len(names))), 3.0))
    width = 0.8 / len(names)
    bars: list[list] = []          # [machine, day, t/h] of each bar, for a test to read
    for j, m in enumerate(names):
        mine = {str(d["day"]): d for d in daily if d["machine_id"] == m}
        xs = [i for i, day in enumerate(day_list) if day in mine]
        ys = [mine[day_list[i]]["tonnes"] / mine[day_list[i]]["hours"]
              if mine[day_list[i]]["hours"] else 0 for i in xs]
        ax.bar([x - 0.4 + width * (j + 0.5) for x in xs], ys, width=width, label=m)
        bars += [[m, day_list[x], round(y, 3)] for x, y in zip(xs, ys, strict=True)]
    step = max(1, len(day_list) // 15)
    ax.set_xticks(range(0, len(day_list), step), day_list[::step], rotation=30, fontsize=7)
    ax.set_xlim(-0.6, len(day_list) - 0.4)
    ax.set_ylabel("tonnes per hour\nof operation")
    ax.legend(fontsize=7)
    rows = []
    for d in daily:
        mid, day = str(d["machine_id"]), str(d["day"])
        where = (f"WHERE customer_id = '{esc}' AND machine_id = {_q(mid)} AND "
                 f"day = DATE {_q(day)}")
        rows.append(
            f"<tr><th>{html.escape(day)}</th><th>{html.escape(mid)}</th>"
            + _cell("td", d["hours"], ".1f", "machine_day", "hours",
                    f"SELECT hours FROM machine_day {where}", machine=mid, day=day)
            + _cell("td", d["tonnes"], ".1f", "machine_day", "tonnes",
                    f"SELECT tonnes FROM machine_day {where}", machine=mid, day=day)
            + _cell("td", d["tonnes"] / d["hours"] if d["hours"] else None, ".1f",
                    "machine_day", "tonnes_per_h",
                    f"SELECT tonnes / nullif(hours, 0) FROM machine_day {where}",
                    machine=mid, day=day)
            + "</tr>")
    daily_html = ('<section id="daily"><h2>Daily productivity</h2>'
                  + _figure(_svg(fig), f"Tonnes moved per hour of operation, per machine and "
                            f"day. Days are calendar days in {zone_text}.",
                            view="machine_day", col="tonnes hours",
                            bars=json.dumps(bars))
                  + "<details><summary>The figures per day</summary><table><tr><th>day</th>"
                    "<th>machine</th><th>hours of operation</th><th>tonnes</th>"
                    "<th>tonnes per hour</th></tr>" + "".join(rows)
                  + "</table></details></section>")
    return daily_html


def build_report(query: Query, customer: str, out: str | Path,
                 catalog_path: str | None = None) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    matplotlib.rcParams["svg.fonttype"] = "none"      # text stays text in the SVG

    esc = customer.replace("'", "''")
    machines = rows_of(query(f"SELECT * FROM machine_profile WHERE customer_id = '{esc}' "
                             "ORDER BY machine_id"))
    if not machines:
        raise ValueError(f"no cycles of customer {customer!r}")
    cust = rows_of(query(f"SELECT * FROM customer_profile WHERE customer_id = '{esc}'"))[0]
    operators = rows_of(query(f"SELECT * FROM operator_profile WHERE customer_id = '{esc}' "
                              "ORDER BY operator"))
    rhist = rows_of(query(f"SELECT * FROM r_histogram WHERE customer_id = '{esc}'"))
    daily = rows_of(query(f"SELECT machine_id, day, hours, tonnes FROM machine_day "
                          f"WHERE customer_id = '{esc}' ORDER BY day, machine_id"))
    trucks_sql = {
        "trucks": "count(*)", "buckets": "avg(buckets)", "tonnes": "avg(tonnes)",
        "tonnes_sd": "stddev_samp(tonnes)", "loading_min": "avg(loading_min)"}
    trucks = rows_of(query("SELECT " + ", ".join(f"{e} AS {k}" for k, e in trucks_sql.items())
                           + f" FROM truck_loads WHERE customer_id = '{esc}'"))[0]
    _, recs = match(query, load_catalog(catalog_path), customer)
    zones = _zones(query, esc)
    try:
        drift = recalibration(query, customer)
    except ValueError:                   # a collector of an older release: no such view
        drift = {}
    weighbridge = _weighbridge(query, esc, plt, zones)
    names = [m["machine_id"] for m in machines]

    # -- the period: first and last local day, machines, hours --------------------------
    span_sql = (f"SELECT {{}} FROM machine_day WHERE customer_id = '{esc}'")
    first = _cell("b", min(str(d["day"]) for d in daily), "s", "machine_day", "day",
                  span_sql.format("CAST(min(day) AS VARCHAR)"))
    last = _cell("b", max(str(d["day"]) for d in daily), "s", "machine_day", "day",
                 span_sql.format("CAST(max(day) AS VARCHAR)"))
    day_set = {str(d["day"]) for d in daily}
    ndays = _cell("span", len(day_set), "d", "machine_day", "day",
                  span_sql.format("count(DISTINCT day)"))
    nmach = _cell("span", cust["machines"], "d", "customer_profile", "machines",
                  f"SELECT machines FROM customer_profile WHERE customer_id = '{esc}'")
    hours = _cell("span", cust["operating_h"], ".1f", "customer_profile", "operating_h",
                  f"SELECT operating_h FROM customer_profile WHERE customer_id = '{esc}'")
    used = sorted({zones.get(m, "UTC") for m in names})
    zone_text = (f"the machines' time zone, {html.escape(used[0])}" if len(used) == 1 else
                 "each machine's own time zone (listed under Machines)")
    made = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    period = f"""<section id="period"><h2>Period covered</h2>
<p class="period">From {first} to {last}: {ndays} {_plural(len(day_set), 'day')} with work, {nmach}
{_plural(cust['machines'], 'machine')}, {hours} hours of operation. Days are calendar
days in {zone_text}: a shift past midnight counts its hours before midnight on the
first day, the rest on the next.</p>
<p class="note">Made {made} from the fleet database, with every figure up to then.</p>
</section>"""

    # -- how to read it -----------------------------------------------------------------
    psi = f"{LONG_DISTANCE:.0f} m"
    reading = f"""<section id="reading"><h2>How to read this report</h2><dl>
<dt>Hours of operation (operating time)</dt><dd>The time each machine's ignition was
on, as the machine measured it (for a day reported by an older on-board unit: from the
first to the last work cycle of the day).</dd>
<dt>Short loading</dt><dd>A loading cycle in which the machine drives at most {psi} with
the filled bucket, from the pile to where it empties it: typically loading trucks.</dd>
<dt>Long loading (load &amp; carry)</dt><dd>A loading cycle with more than {psi} driven
with the filled bucket.</dd>
<dt>Cleaning</dt><dd>Bucket work without loading from a pile: scraping, levelling,
moving spilt material.</dd>
<dt>Idle</dt><dd>Standing still, boom and bucket at rest, for more than a few seconds:
waiting for a truck, for instance.</dd>
<dt>No work cycle recognised</dt><dd>Operating time in none of the above, such as
driving between work places.</dd>
<dt>Bucket load and fill</dt><dd>The load of each bucket, estimated from the lift
hydraulics' pressure; fill is that load as a share of the machine's rated payload.</dd>
<dt>Truck load</dt><dd>Consecutive short loading cycles into one truck, ended by a
pause of more than 30 s or by other work.</dd>
<dt>Shares</dt><dd>Shares of hours of operation, unless a label says otherwise.</dd>
</dl></section>"""

    # -- fleet ------------------------------------------------------------------------
    tsql = f" FROM truck_loads WHERE customer_id = '{esc}'"

    def tc(k: str, spec: str) -> str:
        return _cell("span", trucks[k], spec, "truck_loads", k,
                     f"SELECT {trucks_sql[k]}{tsql}")
    truck = (f"<p>{tc('trucks', 'd')} truck loads: {tc('buckets', '.1f')} buckets and "
             f"{tc('tonnes', '.1f')} t per truck on average (standard deviation "
             f"{tc('tonnes_sd', '.1f')} t), {tc('loading_min', '.1f')} minutes loading each."
             "</p>")
    fleet = (f'<section id="fleet"><h2>Fleet summary</h2>'
             f'{_table("customer_profile", "customer_id", "customer", [cust], FLEET_COLS, esc)}'
             f"{truck}</section>")

    # -- time per activity (figure 14), per machine -------------------------------------
    fig, ax = plt.subplots(figsize=(8, 0.9 + 0.45 * len(machines)))
    left = [0.0] * len(machines)
    for col, label, colour in ACTIVITIES:
        share = [(m[col] or 0) / m["operating_h"] if m["operating_h"] else 0 for m in machines]
        ax.barh(names, share, left=left, color=colour, label=label)
        left = [a + b for a, b in zip(left, share, strict=True)]
    ax.set_xlim(0, 1)
    ax.invert_yaxis()
    ax.xaxis.set_major_formatter(matplotlib.ticker.PercentFormatter(1.0))
    ax.set_xlabel("share of hours of operation")
    ax.legend(ncol=3, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.45 if
              len(machines) < 3 else -0.2))
    activity = ('<section id="activity"><h2>Time per activity</h2>'
                + _figure(_svg(fig), "How each machine's hours of operation divide between "
                          "the kinds of work (see How to read this report).",
                          view="machine_profile", col="short_loading_h long_loading_h "
                          "cleaning_h dormant_h unspecified_h")
                + "</section>")

    machines_html = _machines_section(query, esc, machines, zones)

    distributions = _distributions(query, esc, machines, names, rhist, plt)

    # -- operators --------------------------------------------------------------------
    ops = _table("operator_profile", "operator", "operator", operators, OPERATOR_COLS, esc)
    operators_html = (f'<section id="operators"><h2>Operators</h2>{ops}'
                      f'<p class="note">Tonnes per hour of work: over the time in recognised '
                      f'work cycles, so idle and travel time do not count against an '
                      f'operator.</p></section>')

    daily_html = _daily(daily, names, esc, zone_text, plt)

    recs_html = (f'<section id="recommendations"><h2>Configuration recommendations</h2>'
                 f"<p>Options of the manufacturer's catalog that suit how each machine was "
                 f"used over the period, the best suited first, each with the figures it "
                 f"rests on and the range in which the option suits.</p>"
                 f"{_recommendations(recs, names, esc, drift)}</section>")
    page = f"""<!doctype html><html lang="en"><head><meta charset="utf-8">
<title>Usage report: {html.escape(customer)}</title>
<style>body{{font-family:sans-serif;max-width:62em;margin:2em auto;padding:0 1em;color:#222}}
table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #ccc;padding:3px 8px;
text-align:right}}th{{background:#f4f4f4}}
tr:not(:first-child) th{{white-space:nowrap}}h2{{border-bottom:1px solid #ddd;margin-top:1.6em}}
.note,figcaption,.basis{{color:#555;font-size:90%}}figure{{margin:1em 0}}
dt{{font-weight:bold;margin-top:.4em}}dd{{margin-left:1.5em}}.period{{font-size:110%}}
</style></head><body>
<h1>Wheel loader usage report: {html.escape(customer)}</h1>
{period}{reading}{fleet}{activity}{machines_html}{distributions}{operators_html}
{daily_html}{weighbridge}{recs_html}
</body></html>"""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path
