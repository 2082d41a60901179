"""The usage report as a customer sees it: a small fleet database to report on, and the
report rendered in headless Chromium (its visible text, screenshots per section).

``python -m tests.report_browser --out DIR`` (``make report-check``) builds the fleet,
writes DIR/report.html, checks its visible text for internal names and its charts'
layout (every label inside its chart, no two labels overlapping, none smaller than
MIN_PX), does the same for a one-day fleet (DIR/one-day/report.html) and writes
DIR/screens/<section>.png and DIR/screens/one-day-<section>.png, one per section, to look
at.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np

#: px: the browser window's width
WIDTH = 1280
#: px: the smallest chart text a reader at WIDTH is asked to read
MIN_PX = 11.0
#: px: how far a label's box may reach past its chart's or into another's (anti-aliasing)
SLACK_PX = 0.5
#: the customer of the built fleet
CUSTOMER = "north-quarry"
#: machine -> (model, max_load t, time zone, first local shift start, shift hours, work)
MACHINES = {
    "L120-NIGHT": ("L120H", 6.0, "Europe/Stockholm", "2026-03-02T20:00", 8, "trucks"),
    "L90-CARRY": ("L90H", 4.5, "America/Chicago", "2026-03-03T07:00", 6, "carry"),
}
#: a one-day fleet: two machines on the same local day
ONE_DAY = {
    "L120-DAY": ("L120H", 6.0, "Europe/Stockholm", "2026-03-03T06:00", 8, "trucks"),
    "L90-CARRY": ("L90H", 4.5, "Europe/Stockholm", "2026-03-03T07:00", 6, "carry"),
}
#: the night shift's machine reads 8% high: the weighbridge flags it
BIAS = {"L120-NIGHT": 1.08}


def chromium() -> str | None:
    """The headless browser: $CHROMIUM, or chromium / chromium-browser on PATH."""
    for name in (os.environ.get("CHROMIUM"), "chromium", "chromium-browser",
                 "google-chrome"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _shift(rng, max_load: float, machine: str, start: float, hours: float, work: str,
           seq0: int):
    """Cycles of one shift from ``start`` (Unix s): trucks of 3-6 buckets with waits (one
    bucket in 20 emptied a little behind where it was filled: a negative distance), or
    load & carry; a little cleaning. Returns (cycles, seq after)."""
    from shared import wire
    out, t, seq, end = [], start, seq0, start + 3600 * hours
    bias = BIAS.get(machine, 1.0)
    while t < end - 600:
        if work == "trucks":
            for _ in range(int(rng.integers(3, 7))):
                d = float(rng.uniform(26, 38))
                r = float(rng.uniform(1, 25)) if seq % 20 else -float(rng.uniform(0.2, 2))
                out.append(wire.CycleSummary(
                    seq, "short_loading", t, t + d, "flbfub", r,
                    bias * float(np.clip(rng.normal(0.9, 0.06), 0.4, 1.05)) * max_load,
                    0.09, 0, f"op-{1 + (seq // 200) % 2}"))
                seq, t = seq + 1, t + d + float(rng.uniform(0, 6))
        else:
            d = float(rng.uniform(70, 110))
            out.append(wire.CycleSummary(
                seq, "long_loading", t, t + d, "flbfub", float(rng.normal(85, 25)),
                float(np.clip(rng.normal(0.9, 0.06), 0.5, 1.05)) * max_load, 0.3, 0,
                "op-3"))
            seq, t = seq + 1, t + d + float(rng.uniform(0, 8))
        if rng.random() < 0.15:
            d = float(rng.uniform(40, 90))
            out.append(wire.CycleSummary(seq, "cleaning", t, t + d, "flub", None, None, 0.1,
                                         0, out[-1].operator))
            seq, t = seq + 1, t + d
        d = float(rng.uniform(40, 150))          # the next truck, a pause
        out.append(wire.CycleSummary(seq, "dormant", t, t + d, "da", None, None, 0.05, 0,
                                     out[-1].operator))
        seq, t = seq + 1, t + d + 5
    return out, seq


def build_fleet(path: str | Path, seed: int = 7, days: int = 2,
                machines: dict | None = None) -> Path:
    """A fleet database: ``machines`` (MACHINES: the first on a night shift over local
    midnight) working ``days`` shifts each in their own time zone, operating hours
    reported, and weighbridge tickets for the trucks of the truck loaders."""
    from collector.store.db import Store
    from collector.usage.tickets import Ticket, import_rows
    from shared import wire
    rng = np.random.default_rng(seed)
    path = Path(path)
    st = Store(path)
    try:
        now = dt.datetime(2026, 3, 10, tzinfo=dt.UTC).timestamp()
        tickets: list[Ticket] = []
        for m, (model, max_load, zone, first, hours, work) in (machines or MACHINES).items():
            st.upsert_machine(wire.Hello(1, CUSTOMER, m, model, max_load, "t"), now)
            st.set_machine_tz(m, zone)
            seq, rows, ops = 0, [], []
            for k in range(days):
                local = dt.datetime.fromisoformat(first).replace(tzinfo=ZoneInfo(zone))
                start = (local + dt.timedelta(days=k)).timestamp()
                cycles, seq = _shift(rng, max_load, m, start, hours, work, seq)
                rows += [(CUSTOMER, m, c) for c in cycles]
                for h in range(int(start // 3600), int((start + 3600 * hours) // 3600)):
                    ops.append((CUSTOMER, m, wire.OperatingHour(f"{m}-{k}", h * 3600,
                                                                3600.0, 3500.0, 22.0)))
            st.insert_cycles(rows, now)
            st.upsert_operating(ops, now)
            if work == "trucks":
                tickets += _tickets(rng, rows, m)
        import_rows(st.con, tickets, now)
    finally:
        st.close()
    return path


def _tickets(rng, rows, machine: str) -> list:
    """One ticket per truck (a run of short loading cycles), weighed 150 s after its
    last bucket, at its true tonnes (the estimate divided by the machine's bias) with 1%
    scale noise."""
    from collector.usage.tickets import Ticket
    out, run = [], []
    for _, _, c in rows + [(None, None, None)]:
        if c is not None and c.kind == "short_loading":
            run.append(c)
            continue
        if run:
            true = sum(x.load for x in run) / BIAS.get(machine, 1.0)
            out.append(Ticket(0, CUSTOMER, f"W{machine[-5:]}{len(out):04d}", run[-1].end + 150,
                              round(true * float(rng.normal(1, 0.01)), 2), None, None,
                              0.0, 600.0, "scale.csv"))
        run = []
    return out


# -- the browser --------------------------------------------------------------------------

_DUMP = """<script>
document.querySelectorAll('details').forEach(d => d.open = true);
const out = {text: document.body.innerText,
             sections: [...document.querySelectorAll('section')].map(s => s.id),
             heights: Object.fromEntries([...document.querySelectorAll('section')].map(
                 s => [s.id, Math.ceil(s.getBoundingClientRect().height)]))};
document.documentElement.innerHTML = '<body><pre id="dump"></pre></body>';
document.getElementById('dump').textContent = JSON.stringify(out);
</script>"""


def _run(browser: str, args: list[str], timeout: float = 60) -> str:
    with tempfile.TemporaryDirectory(prefix="report_chromium_") as profile:
        r = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu",
                            "--no-first-run", "--disable-extensions", "--hide-scrollbars",
                            f"--user-data-dir={profile}", *args],
                           capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"{browser} exited {r.returncode}: {r.stderr[-2000:]}")
    return r.stdout


def _with(page: Path, extra: str, name: str) -> Path:
    """A copy of the report beside it with ``extra`` added at the end of its body."""
    page = page.resolve()
    text = page.read_text(encoding="utf-8")
    out = page.with_name(name)
    out.write_text(text.replace("</body>", extra + "</body>", 1), encoding="utf-8")
    return out


def visible_text(browser: str, page: Path) -> dict:
    """What the browser shows of the report, as the reader sees it: ``text`` (innerText:
    laid out, CSS applied, every <details> opened, the charts' labels included), the
    ``sections`` in page order and their ``heights`` (px, every <details> open)."""
    return _probed(browser, page, _DUMP, ".visible-probe.html", "text")


def screenshot(browser: str, page: Path, section: str | None, out: Path,
               height: int = 1400) -> Path:
    """A PNG of one section of the report (the whole page with ``section`` None), every
    <details> opened."""
    style = "<script>document.querySelectorAll('details').forEach(d => d.open = true)</script>"
    if section is not None:
        style += f"<style>section:not(#{section}),h1{{display:none}}body{{margin-top:0}}</style>"
    shot = _with(page, style, f".shot-{section or 'page'}.html")
    try:
        _run(browser, [f"--screenshot={out}", f"--window-size={WIDTH},{height}",
                       shot.as_uri()])
    finally:
        shot.unlink()
    return out


_LAYOUT = """<script>
document.querySelectorAll('details').forEach(d => d.open = true);
const box = r => ({left: r.left, top: r.top, right: r.right, bottom: r.bottom});
const charts = [...document.querySelectorAll('figure svg')].map((svg, k) => ({
    chart: (svg.closest('section') || {}).id + ' chart ' + (k + 1), box: box(
        svg.getBoundingClientRect()),
    texts: [...svg.querySelectorAll('text')].filter(t => t.textContent.trim()).map(t => {
        const m = t.getScreenCTM(), b = t.getBBox();
        const at = (x, y) => { const p = new DOMPoint(x, y).matrixTransform(m);
                               return [p.x, p.y]; };
        return {text: t.textContent.trim(),
                corners: [at(b.x, b.y), at(b.x + b.width, b.y),
                          at(b.x + b.width, b.y + b.height), at(b.x, b.y + b.height)],
                px: parseFloat(getComputedStyle(t).fontSize) * Math.hypot(m.a, m.b)};
    })}));
document.documentElement.innerHTML = '<body><pre id="dump"></pre></body>';
document.getElementById('dump').textContent = JSON.stringify(charts);
</script>"""


def chart_layout(browser: str, page: Path) -> list[dict]:
    """The charts as laid out at WIDTH px: per inline SVG its ``chart`` (section and
    number) and ``box`` (px), and its ``texts``: each label's ``text``, the ``corners``
    of its box as drawn (px, turned with the label) and its rendered font size ``px``."""
    return _probed(browser, page, _LAYOUT, ".layout-probe.html", "layout")


def _probed(browser: str, page: Path, script: str, suffix: str, what: str):
    """What ``script`` (added to a copy of ``page``) wrote into its <pre id="dump">, as
    JSON, from the DOM the browser dumps at WIDTH px."""
    probe = _with(page, script, suffix)
    try:
        dom = _run(browser, [f"--window-size={WIDTH},1000", "--dump-dom", probe.as_uri()])
    finally:
        probe.unlink()
    m = re.search(r'<pre id="dump">(.*)</pre>', dom, re.S)
    if not m:
        raise RuntimeError(f"the browser gave no {what} of the report")
    import html
    return json.loads(html.unescape(m.group(1)))


def _overlap(a: list[list[float]], b: list[list[float]]) -> float:
    """px: how far two labels' boxes (corners, each a rectangle turned any way) reach
    into each other, by separating axes: the least overlap of their shadows on the four
    edges' normals (<= 0: apart)."""
    least = float("inf")
    for quad in (a, b):
        for (x0, y0), (x1, y1) in zip(quad[:2], quad[1:3], strict=True):
            nx, ny = y0 - y1, x1 - x0
            norm = (nx * nx + ny * ny) ** 0.5 or 1.0
            pa = [(x * nx + y * ny) / norm for x, y in a]
            pb = [(x * nx + y * ny) / norm for x, y in b]
            least = min(least, min(max(pa), max(pb)) - max(min(pa), min(pb)))
    return least


def layout_problems(charts: list[dict], min_px: float = MIN_PX,
                    slack: float = SLACK_PX) -> list[str]:
    """What a reader of ``charts`` (chart_layout's) could not read: a label reaching out
    of its chart, two labels over each other, a label smaller than ``min_px``."""
    out = []
    for c in charts:
        cb = c["box"]
        for t in c["texts"]:
            xs, ys = [p[0] for p in t["corners"]], [p[1] for p in t["corners"]]
            if (min(xs) < cb["left"] - slack or max(xs) > cb["right"] + slack
                    or min(ys) < cb["top"] - slack or max(ys) > cb["bottom"] + slack):
                out.append(f"{c['chart']}: {t['text']!r} reaches out of its chart")
            if t["px"] < min_px:
                out.append(f"{c['chart']}: {t['text']!r} is {t['px']:.1f} px, under "
                           f"{min_px:g} px")
    every = [(c["chart"], t) for c in charts for t in c["texts"]]
    for i, (ca, a) in enumerate(every):
        for cb_, b in every[i + 1:]:
            if _overlap(a["corners"], b["corners"]) > slack:
                out.append(f"{ca}: {a['text']!r} overlaps {cb_}: {b['text']!r}")
    return out


#: what a customer must never read: the views' and columns' names, a symbol unexplained
INTERNAL = re.compile(
    r"\b(cycle_facts|machine_day|machine_profile|machine_week|customer_profile|"
    r"operator_profile|r_histogram|truck_loads|ticket_matches|unmatched_tickets|"
    r"unmatched_trucks|machine_reconciliation|machine_drift|recommendations_sql|"
    r"customer_id|machine_id)\b|\b[a-z]+_[a-z_]+\b|\bpsi\b|README|SPEC|STYLE|\(\w+_\w+\)",
    re.I)


def internal_names(text: str) -> list[str]:
    return sorted({m.group(0) for m in INTERNAL.finditer(text)})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m tests.report_browser",
        description="Build a small fleet, write its usage report to OUT/report.html, check "
                    "the text a browser shows of it for internal names and write a "
                    "screenshot per section to OUT/screens (headless Chromium).")
    ap.add_argument("--out", required=True, metavar="DIR")
    ap.add_argument("--db", metavar="FILE", help="report on this fleet database instead "
                                                 "(with --customer)")
    ap.add_argument("--customer", default=CUSTOMER)
    args = ap.parse_args(argv)
    from collector.publish.report import SECTIONS, build_report
    from collector.query.run import run_sql
    browser = chromium()
    if browser is None:
        print("error: no chromium on PATH (Debian: apt-get install -y chromium)",
              file=sys.stderr)
        return 2
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    db = Path(args.db) if args.db else out / "fleet.duckdb"
    if not args.db:
        db.unlink(missing_ok=True)
        build_fleet(db)
    pages = [("", build_report(lambda q: run_sql(str(db), q), args.customer, out))]
    if not args.db:
        one = out / "one-day" / "fleet.duckdb"
        one.parent.mkdir(exist_ok=True)
        one.unlink(missing_ok=True)
        build_fleet(one, days=1, machines=ONE_DAY)
        pages.append(("one-day-", build_report(lambda q: run_sql(str(one), q), CUSTOMER,
                                               one.parent)))
    screens = out / "screens"
    screens.mkdir(exist_ok=True)
    bad: list[str] = []
    problems: list[str] = []
    for prefix, page in pages:
        seen = visible_text(browser, page)
        bad += internal_names(seen["text"])
        problems += [prefix + p for p in layout_problems(chart_layout(browser, page))]
        for i, (sid, _) in enumerate(SECTIONS):
            if sid in seen["sections"]:
                screenshot(browser, page, sid, screens / f"{prefix}{i:02d}-{sid}.png",
                           seen["heights"][sid] + 60)
    print(f"wrote {', '.join(str(p) for _, p in pages)} and "
          f"{len(list(screens.glob('*.png')))} screenshots in {screens}")
    for p in problems:
        print(f"error: {p}", file=sys.stderr)
    if bad:
        print(f"error: the report shows internal names: {', '.join(sorted(set(bad)))}",
              file=sys.stderr)
    return 1 if bad or problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
