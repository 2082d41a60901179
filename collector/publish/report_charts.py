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

from collector.publish.report_html import Query, _cell, _figure, _plural, _q, _svg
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
#: the charts' text, in pt: 9.5 pt renders 12.7 px at 96 px per inch, legible at 1280 px,
#: as no figure is wider than FIG_MAX_IN and so the page (62em) never scales one down
STYLE: dict[str, Any] = {
    "font.size": 10.0, "axes.titlesize": 10.0, "axes.labelsize": 10.0,
    "xtick.labelsize": 9.5, "ytick.labelsize": 9.5, "legend.fontsize": 9.5,
    "figure.titlesize": 10.0, "figure.labelsize": 10.0, "svg.fonttype": "none"}
#: in: the widest figure (9.5 in = 912 px, inside the page's 62em = 992 px)
FIG_MAX_IN = 9.5
#: in: a histogram beside the other one (two fit side by side in the page)
HALF_IN = 4.7
#: in: a small multiple's height, per machine
PANEL_IN = 1.25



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
    fig, ax = plt.subplots(figsize=(8, 1.6 + 0.45 * len(machines)), layout="constrained")
    left = [0.0] * len(machines)
    for col, label, colour in ACTIVITIES:
        share = [(m[col] or 0) / m["operating_h"] if m["operating_h"] else 0 for m in machines]
        ax.barh(names, share, left=left, color=colour, label=label)
        left = [a + b for a, b in zip(left, share, strict=True)]
    ax.set_xlim(0, 1)
    ax.invert_yaxis()
    ax.xaxis.set_major_formatter(matplotlib.ticker.PercentFormatter(1.0))
    ax.set_xlabel("share of hours of operation")
    fig.legend(ncol=3, loc="outside upper center", frameon=False)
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
    fig, ax = plt.subplots(figsize=(8, 3.6), layout="constrained")
    walls: list[datetime] = []           # every point's time, for the axis' labels
    for m in sorted({d["machine_id"] for d in drift}):
        pts = [d for d in drift if d["machine_id"] == m and d["n"] >= MIN_TRUCKS]
        if not pts:
            continue
        x = local_walls(zone, [str(d["weighed_at"]) for d in pts])
        walls += x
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
    locator = mdates.AutoDateLocator(tz=UTC, maxticks=8)   # the walls are naive: no shift
    ax.xaxis.set_major_locator(locator)
    # ISO dates as in the rest of the report, at each midnight's tick; the date aside
    # (matplotlib's offset) only when every point is on one day and no tick shows it
    ax.xaxis.set_major_formatter(mdates.ConciseDateFormatter(
        locator, tz=UTC, formats=["%Y", "%Y-%m", "%Y-%m-%d", "%H:%M", "%H:%M", "%S.%f"],
        zero_formats=["", "%Y", "%Y-%m", "%Y-%m-%d", "%H:%M", "%H:%M"],
        offset_formats=["", "%Y", "%Y-%m", "%Y-%m-%d", "%Y-%m-%d", "%Y-%m-%d %H:%M"],
        show_offset=len({t.date() for t in walls}) == 1))
    fig.legend(loc="outside upper center", ncol=2, frameon=False)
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
{_plural(lost["tickets"]["n"], "ticket")} and {lost_k} {_plural(lost["trucks"]["n"], "truck")}
loaded while the tickets were weighed.</p>
{_figure(svg, caption, view="machine_drift", col="ratio")}
<p>Per machine and day (the machine's local day of the truck's first bucket):</p>
{table}</section>"""


def _panels(plt: Any, n: int) -> tuple[Any, list[Any]]:
    """A figure of ``n`` small multiples stacked, one per machine, sharing the x axis
    (the same bins) but each with its own count scale, so that a machine with a few
    cycles per bin is not flattened by another's hundreds."""
    fig, axs = plt.subplots(max(n, 1), 1, figsize=(HALF_IN, 0.9 + PANEL_IN * max(n, 1)),
                            sharex=True, squeeze=False, layout="constrained")
    return fig, [a[0] for a in axs]


def _panel(ax: Any, counts: list[int], edges: list[float], colour: str, title: str) -> None:
    """One machine's histogram: its bins filled (a lone bin, such as the -5..0 m of a
    negative distance, shows as a block), whole counts on its own scale."""
    from matplotlib.ticker import MaxNLocator
    ax.stairs(counts, edges, fill=True, color=colour, alpha=0.3)
    ax.stairs(counts, edges, color=colour, lw=1.5)
    ax.set_ylim(0, max(counts) * 1.1)
    ax.yaxis.set_major_locator(MaxNLocator(nbins=4, integer=True))
    ax.set_title(title, loc="left")


def _distance_hist(names: list[str], rhist: list[dict[str, Any]], psi: str,
                   colours: dict[str, str], plt: Any) -> tuple[str, dict[str, dict[str, Any]]]:
    """The loaded distance histogram in 5 m bins, a panel per machine; (SVG, the bins
    drawn)."""
    r_drawn: dict[str, dict[str, Any]] = {}
    r_bins = sorted({float(h["r_from_m"]) for h in rhist})
    if not r_bins:
        return "", r_drawn
    edges = [r_bins[0] + 5 * i for i in range(int((r_bins[-1] - r_bins[0]) / 5) + 2)]
    for m in names:
        got = {float(h["r_from_m"]): h["cycles"] for h in rhist if h["machine_id"] == m}
        counts = [got.get(e, 0) for e in edges[:-1]]
        if any(counts):
            r_drawn[m] = {"edges": edges, "counts": counts}
    fig, axs = _panels(plt, len(r_drawn))
    for k, (m, d) in enumerate(r_drawn.items()):
        _panel(axs[k], d["counts"], edges, colours[m], m)
        axs[k].axvline(LONG_DISTANCE, color="k", lw=0.9, ls=":",
                       label=f"{psi}: short | long loading" if k == 0 else None)
    axs[-1].set_xlabel("distance driven with the filled bucket,\nm (5 m bins)")
    fig.supylabel("loading cycles")
    fig.legend(loc="outside upper center", frameon=False)
    return _svg(fig), r_drawn


def _load_hist(query: Query, esc: str, machines: list[dict[str, Any]],
               names: list[str], colours: dict[str, str], plt: Any) -> tuple[str, dict[str, Any]]:
    """The bucket load histogram, the same bins for every machine, a panel per machine
    with its rated payload dotted; (SVG, the figure's data attributes: bins and
    counts)."""
    lim = rows_of(query(f"SELECT min(load) AS lo, max(load) AS hi FROM cycle_facts WHERE "
                        f"customer_id = '{esc}' AND is_loading AND load IS NOT NULL"))[0]
    if lim["hi"] is None:
        return "", {}
    rated = {m["machine_id"]: m["max_load"] for m in machines}
    w, lo, n = load_bins(float(lim["lo"]), max(float(lim["hi"]),
                                               max((r or 0) for r in rated.values())))
    lsql = (f"SELECT machine_id, CAST(floor((load - {lo!r}) / {w!r}) AS INTEGER) AS bin, "
            f"count(*) AS cycles FROM cycle_facts WHERE customer_id = '{esc}' AND "
            f"is_loading AND load IS NOT NULL GROUP BY ALL ORDER BY ALL")
    lh = rows_of(query(lsql))
    edges = [lo + w * i for i in range(n + 1)]
    drawn: dict[str, dict] = {}        # per machine the bins drawn, for a test to read
    for m in names:
        counts = [0] * n
        for h in lh:
            if h["machine_id"] == m:
                counts[h["bin"]] = h["cycles"]
        if any(counts):
            drawn[m] = {"edges": [round(e, 6) for e in edges], "counts": counts}
    fig, axs = _panels(plt, len(drawn))
    for k, (m, d) in enumerate(drawn.items()):
        title = f"{m}: rated payload {rated[m]:g} t" if rated.get(m) else m
        _panel(axs[k], d["counts"], edges, colours[m], title)
        if rated.get(m):
            axs[k].axvline(rated[m], color="k", lw=0.9, ls=":",
                           label="rated payload" if k == 0 else None)
    axs[-1].set_xlabel(f"bucket load, t ({w:g} t bins)")
    fig.supylabel("loading cycles")
    if axs[0].get_legend_handles_labels()[0]:
        fig.legend(loc="outside upper center", frameon=False)
    bins_attr = {"bin-width": f"{w:g}", "first-edge": f"{lo:g}", "bins": n,
                 "counts-sql": lsql, "drawn": json.dumps(drawn)}
    return _svg(fig), bins_attr


def _distributions(query: Query, esc: str, machines: list[dict[str, Any]], names: list[str],
                   rhist: list[dict[str, Any]], plt: Any) -> str:
    """Loaded distance and bucket load histograms, the same bins for every machine, side
    by side: a panel per machine in each, the same machine in the same colour."""
    psi = f"{LONG_DISTANCE:.0f} m"
    colours = {m: f"C{i % 10}" for i, m in enumerate(names)}
    r_svg, r_drawn = _distance_hist(names, rhist, psi, colours, plt)
    l_svg, bins_attr = _load_hist(query, esc, machines, names, colours, plt)
    bins_attr["r-drawn"] = json.dumps(r_drawn)
    caption = (f"Left: how far each loading cycle carried the filled bucket, from the pile "
               f"to where it was emptied; at most {psi} (the dotted line) counts as short "
               f"loading (truck loading), more as long loading (load &amp; carry). Right: the "
               f"estimated load of each bucket; dotted: the machine's rated payload. Both "
               f"charts use the same bins for every machine; each machine's counts have "
               f"their own scale.")
    distributions = ('<section id="distributions"><h2>Loaded distance and bucket load</h2>'
                     + _figure(f'<div class="charts">{r_svg}{l_svg}</div>', caption,
                               view="r_histogram cycle_facts",
                               col="r_from_m cycles load", **bins_attr)
                     + "</section>")
    return distributions


def daily_layout(day_list: list[str], names: list[str],
                 worked: set[tuple[str, str]]) -> dict[str, Any]:
    """Where the daily chart's bars go. ``worked``: the (machine, day) pairs with a bar.

    Over several days: a group per day under its date, a bar per machine in the group
    at the machine's place, a legend naming the machines. Over one day: a bar per
    machine under its name, the date in the axis label, no legend (grouping one day
    would put the date under the gap between two wide bars).

    Returns ``bars`` ([machine, day, x, width] each), ``ticks`` ([x, label] each),
    ``xlabel``, ``legend`` (bool), ``xlim`` and ``width_in`` (the figure's width, in)."""
    if len(day_list) == 1:
        day = day_list[0]
        mine = [m for m in names if (m, day) in worked]
        bars = [[m, day, float(j), 0.6] for j, m in enumerate(mine)]
        return {"bars": bars, "ticks": [[b[2], b[0]] for b in bars],
                "xlabel": f"machine, on {day}", "legend": False,
                "xlim": [-0.7, len(mine) - 0.3],
                "width_in": min(FIG_MAX_IN, max(3.6, 1.8 + 1.1 * len(mine)))}
    width = 0.8 / len(names)
    bars = [[m, day, i - 0.4 + width * (j + 0.5), width]
            for i, day in enumerate(day_list) for j, m in enumerate(names)
            if (m, day) in worked]
    step = max(1, len(day_list) // 12)
    return {"bars": bars, "ticks": [[float(i), day_list[i]]
                                    for i in range(0, len(day_list), step)],
            "xlabel": "day", "legend": True, "xlim": [-0.6, len(day_list) - 0.4],
            "width_in": min(FIG_MAX_IN, max(6.0, 2 + 0.35 * len(day_list) * len(names)))}


def _daily(daily: list[dict[str, Any]], names: list[str], esc: str, zone_text: str,
           plt: Any) -> str:
    """Daily productivity over each machine's local days."""
    day_list = sorted({str(d["day"]) for d in daily})
    by = {(str(d["machine_id"]), str(d["day"])): d for d in daily}
    lay = daily_layout(day_list, names, set(by))
    fig, ax = plt.subplots(figsize=(lay["width_in"], 3.4), layout="constrained")
    colours = {m: f"C{i % 10}" for i, m in enumerate(names)}
    bars: list[list] = []    # [machine, day, t/h, x, width] of each bar, for a test to read
    for m in names:
        mine = [b for b in lay["bars"] if b[0] == m]
        if not mine:
            continue
        ys = [by[m, day]["tonnes"] / by[m, day]["hours"] if by[m, day]["hours"] else 0
              for _, day, _, _ in mine]
        ax.bar([b[2] for b in mine], ys, width=[b[3] for b in mine], color=colours[m],
               label=m)
        bars += [[m, day, round(y, 3), round(x, 6), round(w, 6)]
                 for (_, day, x, w), y in zip(mine, ys, strict=True)]
    rotate = lay["legend"] and len(lay["ticks"]) > 6
    ax.set_xticks([t[0] for t in lay["ticks"]], [t[1] for t in lay["ticks"]],
                  rotation=30 if rotate else 0, ha="right" if rotate else "center")
    ax.set_xlim(*lay["xlim"])
    ax.set_xlabel(lay["xlabel"])
    ax.set_ylabel("tonnes per hour\nof operation")
    if lay["legend"]:
        fig.legend(loc="outside upper center", ncol=min(4, len(names)), frameon=False)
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
