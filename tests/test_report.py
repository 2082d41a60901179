"""The usage report as its reader gets it: every number traced to SQL through its markup,
the period covered, daily figures over each machine's local days (midnight, DST, a
shift over a UTC midnight), the same load bins for every machine, what each
recommendation rests on, and, rendered in headless Chromium, no internal names in what
a reader sees."""

from __future__ import annotations

import datetime as dt
import json
import re
from html.parser import HTMLParser
from zoneinfo import ZoneInfo

import duckdb
import pytest

from collector.publish.report import SECTIONS, build_report
from collector.publish.report_charts import daily_layout, load_bins
from collector.publish.report_html import _fmt
from collector.query.run import run_sql
from collector.store.db import Store
from collector.usage.match import load_catalog, match
from collector.usage.views import create_views
from shared import wire
from tests.report_browser import (
    CUSTOMER,
    MACHINES,
    MIN_PX,
    ONE_DAY,
    build_fleet,
    chart_layout,
    chromium,
    internal_names,
    layout_problems,
    screenshot,
    visible_text,
)


class _Numbers(HTMLParser):
    """The elements with a data-sql attribute (the numbers) and their text; the
    figures' data attributes."""

    def __init__(self) -> None:
        super().__init__()
        self.cells: list[tuple[dict, str]] = []
        self.figures: list[dict] = []
        self._open: list[tuple[str, dict, list[str]]] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "figure":
            self.figures.append(a)
        if "data-sql" in a:
            self._open.append((tag, a, []))

    def handle_data(self, data):
        for _, _, text in self._open:
            text.append(data)

    def handle_endtag(self, tag):
        if self._open and self._open[-1][0] == tag:
            _, a, text = self._open.pop()
            self.cells.append((a, "".join(text)))


def numbers(page: str) -> _Numbers:
    p = _Numbers()
    p.feed(page)
    return p


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    db = build_fleet(d / "fleet.duckdb")
    page = build_report(lambda q: run_sql(str(db), q), CUSTOMER, d / "out")
    return db, page


def _text(page: str) -> str:
    """The page's text, tags out, white space folded."""
    return re.sub(r"\s+", " ", re.sub(r"<[^>]+>", "", page))


def _q(db, sql):
    r = run_sql(str(db), sql)
    assert r.error is None, (sql, r.error)
    return r.rows


@pytest.fixture
def con(fleet):
    """One read-only connection with this release's views (as the report's queries see
    them), for checking many numbers at once."""
    c = duckdb.connect(str(fleet[0]), read_only=True)
    create_views(c, temp=True)
    yield c
    c.close()


def test_every_number_traces_to_sql(fleet, con):
    db, page = fleet
    got = numbers(page.read_text())
    # the period, fleet, trucks, registry, profiles, operators, days, reconciliation,
    # recommendations: all there
    views = {a["data-view"] for a, _ in got.cells}
    assert views >= {"machine_day", "customer_profile", "truck_loads", "machine_profile",
                     "operator_profile", "machine_reconciliation", "unmatched_tickets",
                     "unmatched_trucks"}
    assert len(got.cells) > 100
    for a, shown in got.cells:
        rows = con.execute(a["data-sql"]).fetchall()
        assert len(rows) == 1, a["data-sql"]
        assert shown == _fmt(rows[0][0], a["data-fmt"]), (a["data-sql"], shown)


def test_period_covered_is_the_local_days(fleet):
    """The night shift's first evening is 2026-03-02 in Stockholm; the Chicago machine's
    last day shift is 2026-03-04 local."""
    db, page = fleet
    text = _text(page.read_text())
    assert "From 2026-03-02 to 2026-03-04: 3 days with work, 2 machines" in text
    hours = _q(db, f"SELECT sum(hours) FROM machine_day WHERE customer_id = '{CUSTOMER}'")[0][0]
    assert f"{hours:.1f} hours of operation" in text and hours == pytest.approx(28.0)
    for m, (*_, zone, _first, _h, _w) in MACHINES.items():
        assert f"<td>{zone}</td>" in page.read_text(), m


def test_daily_bars_per_machine_and_local_day(fleet):
    """One bar per machine and local day: the night shifts split at Stockholm's midnight
    (three days from two nights), the Chicago day shifts on their own days."""
    db, page = fleet
    bars, hours = _daily(page.read_text())
    want = _q(db, "SELECT machine_id, CAST(day AS VARCHAR), tonnes / hours FROM machine_day "
                  f"WHERE customer_id = '{CUSTOMER}' ORDER BY day, machine_id")
    assert len(bars) == len(want) == 5
    assert {(b[0], b[1]): b[2] for b in bars} == {(w[0], w[1]): pytest.approx(w[2], abs=1e-3)
                                                  for w in want}
    assert sorted(d for m, d in hours if m == "L120-NIGHT") == [
        "2026-03-02", "2026-03-03", "2026-03-04"]
    assert sorted(d for m, d in hours if m == "L90-CARRY") == ["2026-03-03", "2026-03-04"]
    # 4 hours before midnight on the first evening, the whole 8-hour night over two days
    assert hours[("L120-NIGHT", "2026-03-02")] == 4.0
    assert hours[("L120-NIGHT", "2026-03-03")] == 8.0


# -- days at their edges -------------------------------------------------------------------

def _machine(st: Store, customer: str, machine: str, zone: str, start_local: str,
             hours: int, max_load: float = 6.0, load: float = 5.0) -> None:
    """A machine in ``zone`` working ``hours`` real hours from ``start_local``: a short
    loading cycle of 50 s each minute, its operating hours reported hour by hour."""
    st.upsert_machine(wire.Hello(1, customer, machine, "L120H", max_load, "t"), 0.0)
    st.set_machine_tz(machine, zone)
    t0 = dt.datetime.fromisoformat(start_local).replace(tzinfo=ZoneInfo(zone)).timestamp()
    cycles = [(customer, machine, wire.CycleSummary(i, "short_loading", t0 + 60 * i,
                                                    t0 + 60 * i + 50, "flbfub", 5.0, load,
                                                    0.1))
              for i in range(60 * hours)]
    st.insert_cycles(cycles, 0.0)
    st.upsert_operating([(customer, machine, wire.OperatingHour("s", int(t0) + 3600 * h,
                                                                3600.0, 3600.0, 20.0))
                         for h in range(hours)], 0.0)


def _daily(page: str) -> tuple[list[list], dict]:
    """(bars of the daily chart, {(machine, day): hours shown in the day table})."""
    got = numbers(page)
    fig = next(f for f in got.figures if "data-bars" in f)
    hours = {(a["data-machine"], a["data-day"]): float(s) for a, s in got.cells
             if a["data-view"] == "machine_day" and a["data-col"] == "hours"}
    return json.loads(fig["data-bars"]), hours


@pytest.fixture(scope="module")
def edges(tmp_path_factory):
    d = tmp_path_factory.mktemp("edges")
    st = Store(d / "e.duckdb")
    # 20:00-04:00 in Stockholm over the night clocks go forward (02:00 -> 03:00): 7 real
    # hours, 4 on the Saturday and 3 on the Sunday
    _machine(st, "dst", "M-DST", "Europe/Stockholm", "2026-03-28T20:00", 7)
    # 06:00-12:00 in Tokyo: 21:00-03:00 UTC, over a UTC midnight but one local day
    _machine(st, "jst", "M-JST", "Asia/Tokyo", "2026-03-03T06:00", 6)
    # two machines of different rated payloads, a load on a bin edge
    _machine(st, "bins", "B-BIG", "UTC", "2026-03-03T06:00", 1, 6.0, 5.0)
    _machine(st, "bins", "B-SMALL", "UTC", "2026-03-03T08:00", 1, 4.5, 3.1)
    st.close()
    db = d / "e.duckdb"
    return db, {c: build_report(lambda q: run_sql(str(db), q), c, d / c).read_text()
                for c in ("dst", "jst", "bins")}


def test_daily_over_local_days_across_midnight_and_dst(edges):
    _, pages = edges
    bars, hours = _daily(pages["dst"])
    assert hours == {("M-DST", "2026-03-28"): 4.0, ("M-DST", "2026-03-29"): 3.0}
    assert [b[:2] for b in bars] == [["M-DST", "2026-03-28"], ["M-DST", "2026-03-29"]]
    # a cycle a minute, 5 t each: 300 t/h on both days, the short one too
    assert [b[2] for b in bars] == [pytest.approx(300.0, rel=0.02)] * 2
    assert "From <b" in pages["dst"] and ">2026-03-28</b> to <b" in pages["dst"]


def test_a_shift_over_a_utc_midnight_is_one_local_day_and_one_bar(edges):
    _, pages = edges
    bars, hours = _daily(pages["jst"])
    assert hours == {("M-JST", "2026-03-03"): 6.0}
    assert len(bars) == 1 and bars[0][:2] == ["M-JST", "2026-03-03"]
    text = _text(pages["jst"])
    assert "From 2026-03-03 to 2026-03-03: 1 day with work, 1 machine," in text
    assert "calendar days in the machines' time zone, Asia/Tokyo" in text


@pytest.fixture(scope="module")
def one_day(tmp_path_factory):
    """Two machines on one local day."""
    d = tmp_path_factory.mktemp("one_day")
    db = build_fleet(d / "fleet.duckdb", days=1, machines=ONE_DAY)
    return db, build_report(lambda q: run_sql(str(db), q), CUSTOMER, d / "out")


def test_one_day_draws_a_bar_per_machine_under_its_name():
    """One day, two machines: each bar centred on its own tick, named by the machine,
    the date in the axis label; not a group of two wide bars with the date under the
    gap between them."""
    lay = daily_layout(["2026-03-03"], ["A", "B", "C"], {("A", "2026-03-03"),
                                                         ("C", "2026-03-03")})
    assert [b[:2] for b in lay["bars"]] == [["A", "2026-03-03"], ["C", "2026-03-03"]]
    assert lay["ticks"] == [[b[2], b[0]] for b in lay["bars"]]
    assert [b[2] for b in lay["bars"]] == [0.0, 1.0] and lay["xlim"] == [-0.7, 0.7 + 1]
    assert all(b[3] <= 0.6 for b in lay["bars"])          # bars apart, not touching
    assert "2026-03-03" in lay["xlabel"] and not lay["legend"]
    assert lay["width_in"] < 6                              # narrow, not stretched
    # over several days: groups under their dates, each bar inside its day's slot
    lay = daily_layout(["d1", "d2"], ["A", "B"], {("A", "d1"), ("A", "d2"), ("B", "d2")})
    assert lay["ticks"] == [[0.0, "d1"], [1.0, "d2"]] and lay["legend"]
    for m, day, x, w in lay["bars"]:
        i = ["d1", "d2"].index(day)
        assert i - 0.4 - 1e-9 <= x - w / 2 and x + w / 2 <= i + 0.4 + 1e-9, (m, day)


def test_a_one_day_report_draws_its_bars_under_the_machines(one_day):
    db, page = one_day
    bars, hours = _daily(page.read_text())
    assert {(m, d) for m, d in hours} == {(m, "2026-03-03") for m in ONE_DAY}
    assert [(b[0], b[1], b[3], b[4]) for b in bars] == [
        (m, "2026-03-03", float(j), 0.6) for j, m in enumerate(ONE_DAY)]
    assert "machine, on 2026-03-03" in page.read_text()


def test_load_bins_at_their_edges():
    assert load_bins(0.0, 6.0) == (0.25, 0.0, 25)       # 6.0 in the last bin, not beyond
    assert load_bins(0.0, 7.49) == (0.25, 0.0, 30)      # 30 bins of 0.25 t at most
    assert load_bins(0.0, 7.5) == (0.5, 0.0, 16)
    assert load_bins(-0.3, 6.0) == (0.25, -0.5, 27)     # a negative estimate has a bin
    assert load_bins(0.0, 400.0)[0] == 20.0


def test_the_same_load_bins_for_every_machine(edges):
    """B-BIG (6 t, every bucket 5.0 t: on an edge) and B-SMALL (4.5 t, 3.1 t) share one
    set of bins, from 0 past the larger rated payload; each bucket in its bin."""
    db, pages = edges
    fig = next(f for f in numbers(pages["bins"]).figures if "data-bin-width" in f)
    assert (fig["data-bin-width"], fig["data-first-edge"], fig["data-bins"]) == \
        ("0.25", "0", "25")
    counts = {(r[0], r[1]): r[2] for r in _q(db, fig["data-counts-sql"])}
    assert counts == {("B-BIG", 20): 60, ("B-SMALL", 12): 60}   # 5.0 in [5.0, 5.25)
    drawn = json.loads(fig["data-drawn"])
    edges = [0.25 * i for i in range(26)]
    assert drawn == {"B-BIG": {"edges": edges, "counts": [60 if i == 20 else 0
                                                          for i in range(25)]},
                     "B-SMALL": {"edges": edges, "counts": [60 if i == 12 else 0
                                                            for i in range(25)]}}
    assert "bucket load, t (0.25 t bins)" in pages["bins"]
    assert "same bins for every machine" in pages["bins"]


def test_loaded_distance_in_the_same_5_m_bins_for_every_machine(fleet):
    db, page = fleet
    fig = next(f for f in numbers(page.read_text()).figures if "data-r-drawn" in f)
    drawn = json.loads(fig["data-r-drawn"])
    assert set(drawn) == set(MACHINES)
    edges = drawn["L120-NIGHT"]["edges"]
    assert all(d["edges"] == edges for d in drawn.values())
    assert {b - a for a, b in zip(edges, edges[1:], strict=False)} == {5.0}
    for m, d in drawn.items():
        want = _q(db, f"SELECT floor(distance / 5) * 5 AS b, count(*) FROM cycles WHERE "
                      f"machine_id = '{m}' AND kind LIKE '%loading' AND distance IS NOT "
                      "NULL GROUP BY b")
        assert {e: c for e, c in zip(edges, d["counts"], strict=False) if c} == \
            {b: c for b, c in want}, m


# -- what the recommendations rest on -----------------------------------------------------

def test_each_recommendation_says_what_it_rests_on(fleet):
    db, page = fleet
    text = _text(page.read_text())
    _, recs = match(lambda q: run_sql(str(db), q), load_catalog(), CUSTOMER)
    assert {r.option.id for r in recs} >= {"lockup_converter", "bucket_up"}
    words = {">=": "{} or more", "<=": "{} or less", ">": "more than {}", "<": "less than {}"}
    for r in recs:
        assert r.option.name in text
        for c in r.option.conditions:
            shown = format(r.figures[c.figure], c.format)
            limit = words[c.op].format(format(c.value, c.format) + c.unit)
            assert f"{c.label} {shown}{c.unit} (suits {limit})" in text, (r.option.id, c)
    # the flagged machine's bucket-size advice rests on the load estimate it doubts
    l120 = text[text.index("L120-NIGHT Next bucket") if "L120-NIGHT Next bucket" in text
                else text.rindex("L120-NIGHT"):]
    assert "Next bucket size up" in l120.split("L90-CARRY")[0]
    from collector.usage.tickets import recalibration
    state = recalibration(lambda q: run_sql(str(db), q), CUSTOMER)["L120-NIGHT"]
    assert state["flag"] and state["ratio"] < 0.95           # the 8% bias, seen
    assert (f"Check first: this rests on the bucket-load estimate, and the weighbridge's "
            f"tickets weigh {100 * (1 - state['ratio']):.1f}% less than it over this "
            f"machine's last 20 matched trucks") in l120.split("L90-CARRY")[0]
    assert text.count("Check first") == 1


# -- in a real browser ------------------------------------------------------------------------

def test_a_reader_sees_no_internal_names(fleet, tmp_path):
    """Rendered by headless Chromium: the text a reader sees (tables, notes, the charts'
    labels) names no view, no column, no symbol unexplained; every section shows."""
    browser = chromium()
    if browser is None:
        pytest.skip("no chromium on PATH: make report-check installs Debian's package "
                    "(apt-get install -y chromium)")
    _, page = fleet
    seen = visible_text(browser, page)
    assert seen["sections"] == [s for s, _ in SECTIONS]
    assert internal_names(seen["text"]) == []
    text = seen["text"]
    for heading in (h for _, h in SECTIONS):
        assert heading in text
    # the charts' text is in what the browser shows (inline SVG), explained
    assert "bucket load, t (0.25 t bins)" in text
    assert "30 m: short | long loading" in text
    assert "From 2026-03-02 to 2026-03-04" in text
    assert "The figures per day" in text
    assert "2026-03-03\tL90-CARRY" in text          # the day table, opened
    png = screenshot(browser, page, "distributions", tmp_path / "d.png", 600)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_charts_keep_their_labels_inside_apart_and_legible(fleet, edges, one_day,
                                                          tmp_path):
    """Laid out by headless Chromium at 1280 px: every chart label inside its chart's
    SVG, no two labels over each other (the 30 m marker on a fleet whose distances end
    short of it, too), none under 11 px."""
    browser = chromium()
    if browser is None:
        pytest.skip("no chromium on PATH: make report-check installs Debian's package "
                    "(apt-get install -y chromium)")
    pages = {"fleet": fleet[1], "one-day": one_day[1]}
    for name, text in edges[1].items():        # one machine, or r = 5 m for every cycle
        (tmp_path / name).mkdir()
        pages[name] = tmp_path / name / "report.html"
        pages[name].write_text(text, encoding="utf-8")
    for name, page in pages.items():
        charts = chart_layout(browser, page)
        assert len(charts) >= 4 and all(c["texts"] for c in charts), name
        assert layout_problems(charts) == [], name
        assert min(t["px"] for c in charts for t in c["texts"]) >= MIN_PX


def test_the_layout_check_catches_what_it_is_for():
    def label(text, x0, y0, x1, y1, px=12.0):
        return {"text": text, "corners": [[x0, y0], [x1, y0], [x1, y1], [x0, y1]], "px": px}
    box = {"left": 0, "top": 0, "right": 100, "bottom": 50}
    ok = [{"chart": "c", "box": box, "texts": [label("a", 0, 0, 10, 10),
                                                label("b", 10, 0, 20, 10)]}]
    assert layout_problems(ok) == []                       # touching is not overlapping
    out = [{"chart": "c", "box": box, "texts": [label("30 m", 90, 0, 130, 10)]},
           {"chart": "d", "box": {**box, "left": 110, "right": 200},
            "texts": [label("200", 112, 2, 130, 12)]}]
    assert layout_problems(out) == ["c: '30 m' reaches out of its chart",
                                    "c: '30 m' overlaps d: '200'"]
    small = [{"chart": "c", "box": box, "texts": [label("idle", 0, 0, 10, 10, 9.3)]}]
    assert layout_problems(small) == ["c: 'idle' is 9.3 px, under 11 px"]
    # two labels turned 45 degrees side by side: their upright boxes overlap, they do not
    def turned(text, x):
        return {"text": text, "px": 12.0,
                "corners": [[x, 20], [x + 30, -10], [x + 37, -3], [x + 7, 27]]}
    assert layout_problems([{"chart": "c", "box": {**box, "top": -20},
                             "texts": [turned("a", 0), turned("b", 16)]}]) == []
    assert layout_problems([{"chart": "c", "box": {**box, "top": -20},
                             "texts": [turned("a", 0), turned("b", 8)]}]) == [
        "c: 'a' overlaps c: 'b'"]


def test_the_check_catches_what_it_is_for():
    assert internal_names("loaded distance (r_histogram); dotted: psi") == \
        ["(r_histogram)", "psi"]
    assert internal_names("share of operating time, machine_profile") == ["machine_profile"]
    assert internal_names("long_loading_h 3.0, see README") == ["README", "long_loading_h"]
    assert internal_names("long loading (load & carry), L120-0042, op-1, 2026-03-02") == []


def test_the_drift_plot_draws_times_by_the_views_zone_rules():
    """Its time axis is the machines' wall time as the views count it (DuckDB's ICU):
    America/Vancouver stayed on -07:00 from November 2026 in ICU's rules, where an older
    system tz database goes back to -08:00."""
    from collector.publish.report_charts import local_walls
    got = local_walls("America/Vancouver", ["2026-12-15T20:00:00+00:00",
                                            "2026-07-01T20:00:00+00:00"])
    want = [duckdb.sql(f"SELECT timezone('America/Vancouver', TIMESTAMPTZ '{t}')")
            .fetchall()[0][0] for t in ("2026-12-15 20:00:00+00", "2026-07-01 20:00:00+00")]
    assert got == want and got[1] == dt.datetime(2026, 7, 1, 13, 0)
    assert local_walls("UTC", ["2026-12-15T20:00:00+00:00"]) == [dt.datetime(2026, 12, 15, 20)]


def test_as_of_is_the_newest_data_or_later():
    """The report says when it was made and when its newest cycle ended; a cycle that
    ends after that moment (a machine's clock ahead) is said, never hidden behind an
    earlier "as of"."""
    from collector.publish.report import as_of

    def query(newest):
        return lambda sql: wire.SqlResult(wire.SCHEMA_VERSION, ["t"], ["DOUBLE"],
                                          [[newest]])
    now = 1_790_000_000.0                      # 2026-09-21 14:13:20 UTC
    assert as_of(query(now - 3600), "c", now) == (
        "Made 2026-09-21 14:13 UTC from the fleet database; its newest cycle ended "
        "2026-09-21 13:13 UTC.")
    assert as_of(query(now), "c", now).endswith("its newest cycle ended 2026-09-21 14:13 UTC.")
    ahead = as_of(query(now + 2 * 3600), "c", now)
    assert "ends 2026-09-21 16:13 UTC, after that: a machine's clock runs ahead" in ahead
    assert as_of(query(None), "c", now) == "Made 2026-09-21 14:13 UTC from the fleet database."
