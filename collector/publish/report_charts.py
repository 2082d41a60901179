"""The usage report's charted sections: time per activity, the loaded distance and
bucket load histograms (the same bins for every machine), daily productivity over each
machine's local days, and the weighbridge reconciliation's drift plot and table.

Each chart is one inline SVG figure whose data attributes hold what it draws, for a test
to read (see collector/publish/report.py).
"""

from __future__ import annotations

import html
import json
import math
from datetime import UTC, datetime
from typing import Any

from collector.publish.report_html import Query, _cell, _figure, _q, _svg
from collector.usage.local_time import IcuZone
from collector.usage.match import rows_of
from collector.usage.tickets import BAND, DRIFT_WINDOW, MIN_TRUCKS, OUTLIER
from shared.profile import IdentifierParams

#: m: the identifier's default split of loading cycles into short and long (psi)
LONG_DISTANCE = IdentifierParams().long_distance
#: t: bin widths the load histogram chooses from (exact in binary, so a load on an edge
#: falls in the same bin in SQL and here)
LOAD_STEPS = (0.25, 0.5, 1.0, 2.0, 5.0, 10.0)
#: at most this many load bins
MAX_BINS = 30
#: the weighbridge table: (machine_reconciliation column, label, format)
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



def local_walls(zone: str, instants: list[str]) -> list[datetime]:
    """ISO instants as naive wall times in ``zone`` by the views' zone rules (DuckDB's
    ICU, not the system's tz database: collector/usage/local_time.py)."""
    icu = IcuZone(zone)
    try:
        walls = icu.walls([datetime.fromisoformat(t).timestamp() for t in instants])
    finally:
        icu.close()
    return [datetime.fromtimestamp(w, UTC).replace(tzinfo=None) for w in walls]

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


def _activity(machines: list[dict[str, Any]], names: list[str], plt: Any) -> str:
    """Time per activity (figure 14), per machine."""
    import matplotlib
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
    return activity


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
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for m in sorted({d["machine_id"] for d in drift}):
        pts = [d for d in drift if d["machine_id"] == m and d["n"] >= MIN_TRUCKS]
        if not pts:
            continue
        x = local_walls(zone, [str(d["weighed_at"]) for d in pts])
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
    ax.xaxis.set_major_formatter(mdates.DateFormatter("%Y-%m-%d %H:%M", tz=UTC))  # walls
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
