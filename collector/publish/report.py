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
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from collector.publish.report_charts import (
    LONG_DISTANCE,
    STYLE,
    _activity,
    _daily,
    _distributions,
    _weighbridge,
)
from collector.publish.report_html import Query, _cell, _plural, _q, _table
from collector.usage.match import Condition, Recommendation, load_catalog, match, rows_of
from collector.usage.tickets import recalibration
from shared.files import replace_file

__all__ = ["build_report", "SECTIONS"]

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
#: the figures that rest on the bucket-load estimate (the weighbridge checks it)
LOAD_FIGURES = {"load_mean", "load_p10", "load_p90", "fill_mean", "tonnes_per_h",
                "tonnes_per_l"}
_OP_WORDS = {">=": "{} or more", "<=": "{} or less", ">": "more than {}", "<": "less than {}"}


def _zones(query: Query, esc: str) -> dict[str, str]:
    try:
        rows = rows_of(query(f"SELECT machine_id, coalesce(tz, 'UTC') AS tz FROM machines "
                             f"WHERE customer_id = '{esc}'"))
    except ValueError:                   # a file from before time zones: all UTC
        return {}
    return {r["machine_id"]: r["tz"] for r in rows}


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


def as_of(query: Query, esc: str, now: float | None = None) -> str:
    """When the report was made and how far its data goes: the newest cycle's end, which
    a machine whose clock runs ahead may put after the moment the report is made (said,
    never hidden behind an earlier "as of")."""
    made = time.time() if now is None else now
    res = rows_of(query("SELECT epoch(max(ended_at)) AS t FROM cycles "
                        f"WHERE customer_id = '{esc}'"))
    newest = res[0]["t"] if res and res[0]["t"] is not None else None

    def utc(t: float) -> str:
        return datetime.fromtimestamp(t, UTC).strftime("%Y-%m-%d %H:%M UTC")
    text = f"Made {utc(made)} from the fleet database"
    if newest is None:
        return text + "."
    if newest <= made:
        return text + f"; its newest cycle ended {utc(newest)}."
    return text + (f"; its newest cycle ends {utc(newest)}, after that: a machine's clock "
                   "runs ahead of the office's.")


def build_report(query: Query, customer: str, out: str | Path,
                 catalog_path: str | None = None) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    matplotlib.style.use(STYLE)           # text stays text in the SVG, legible sizes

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
    made = as_of(query, esc)
    period = f"""<section id="period"><h2>Period covered</h2>
<p class="period">From {first} to {last}: {ndays} {_plural(len(day_set), 'day')} with work, {nmach}
{_plural(cust['machines'], 'machine')}, {hours} hours of operation. Days are calendar
days in {zone_text}: a shift past midnight counts its hours before midnight on the
first day, the rest on the next.</p>
<p class="note">{made}</p>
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

    activity = _activity(machines, names, plt)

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
.charts{{display:flex;flex-wrap:wrap;gap:1em;align-items:flex-start}}
dt{{font-weight:bold;margin-top:.4em}}dd{{margin-left:1.5em}}.period{{font-size:110%}}
</style></head><body>
<h1>Wheel loader usage report: {html.escape(customer)}</h1>
{period}{reading}{fleet}{activity}{machines_html}{distributions}{operators_html}
{daily_html}{weighbridge}{recs_html}
</body></html>"""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "report.html"
    # replaced whole, never written through a link planted at report.html
    replace_file(path, page.encode("utf-8"))
    return path
