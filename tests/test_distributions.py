"""machine_profile's distributions (collector/usage/distributions.py): quantile_cont's
and median's figures over the loading cycles' values at the documented resolution
(loads 0.01 t, durations 0.1 s, distances 0.1 m, halves up), the mean of the exact
loads; and the same figures, to the last bit, from counts per machine and value (the
lake's), in memory bounded by the machines' values at that resolution."""

from __future__ import annotations

import random

import duckdb
import pytest

from collector.usage.distributions import (
    DIST_FROM_CYCLES,
    RESOLUTION,
    counts_select,
    dist_from_counts,
)

T0_US = 1_774_645_200_000_000          # 2026-03-27 21:00 UTC, in microseconds

_TABLE = ("CREATE TABLE cycles (customer_id VARCHAR, machine_id VARCHAR, kind VARCHAR, "
          "load DOUBLE, distance DOUBLE, started_at TIMESTAMPTZ, ended_at TIMESTAMPTZ)")
#: the figures of a dist, as machine_profile takes them
_FIGS = ("SELECT machine_id, load_mean, load_q[1], load_q[2], cycle_q[1], cycle_q[2], "
         "carry_m_median, r_m_median FROM dist ORDER BY machine_id")


def _cycles(rows: list[tuple]) -> duckdb.DuckDBPyConnection:
    """A connection with a cycles table of ``rows``: (machine, kind, load, distance,
    start and end in microseconds); the customer is the machine's first letter."""
    con = duckdb.connect()
    con.execute(_TABLE).fetchall()
    cols = [list(c) for c in zip(*rows, strict=True)]
    con.execute("INSERT INTO cycles SELECT substr(m, 1, 1), m, k, l, d, "
                "make_timestamptz(s), make_timestamptz(e) FROM (SELECT "
                "unnest(?::VARCHAR[]) AS m, unnest(?::VARCHAR[]) AS k, "
                "unnest(?::DOUBLE[]) AS l, unnest(?::DOUBLE[]) AS d, "
                "unnest(?::BIGINT[]) AS s, unnest(?::BIGINT[]) AS e)", cols).fetchall()
    return con


def _cycle(m: str, i: int, load: float | None, dur_ms: int, dist: float | None,
           kind: str = "short_loading") -> tuple:
    s = T0_US + i * 200_000_000
    return (m, kind, load, dist, s, s + dur_ms * 1000)


def _both(con: duckdb.DuckDBPyConnection) -> tuple[list, list]:
    """The figures over the cycles (the database's), and from their counts taken per
    customer (the lake's)."""
    over = con.execute(f"WITH {DIST_FROM_CYCLES} {_FIGS}").fetchall()
    con.execute(f"CREATE OR REPLACE TABLE counts AS {counts_select('SELECT * FROM cycles')}"
                ).fetchall()
    counted = con.execute(f"WITH {dist_from_counts('counts')} {_FIGS}").fetchall()
    return over, counted


def test_the_resolution_is_documented_and_halves_go_up():
    """By hand: 11 loading cycles, so p10 is the 2nd value, the median the 6th, p90 the
    10th ((n - 1) p an integer: no interpolation). Machine A has those values just below
    a half of the resolution, B exactly on it (1.005 t is 1.00499999... as a double, and
    must still go up: to the kg first, as the agent reports it)."""
    assert RESOLUTION == {"load_t": 0.01, "cycle_s": 0.1, "distance_m": 0.1}
    rows = []
    for m, below in (("A", True), ("B", False)):
        d = 1 if below else 0                      # one kg, ms or mm under the half
        loads = [0.5, 1.005 - d / 1000, *[2.0] * 7, 2.995 - d / 1000, 4.0]
        durs = [30000, 31000, 32000, 33000, 34000, 35250 - d, 36000, 37000, 38000,
                60050 - d, 90000]
        dists = [1.0, 2.0, 3.0, 4.0, 5.0, 10.05 - d / 1000, 11.0, 12.0, 13.0, 14.0, 15.0]
        for i in range(11):     # the 1st, 6th and 11th long: the carry's median the 6th
            rows.append(_cycle(m, i, loads[i], durs[i], dists[i],
                               "long_loading" if i in (0, 5, 10) else "short_loading"))
        rows.append(_cycle(m, 11, 3.0, 10_000, None, "cleaning"))     # not loading
    for got in _both(_cycles(rows)):
        by = {r[0]: r[1:] for r in got}
        assert by["A"][1:] == (1.0, 2.99, 35.2, 60.0, 10.0, 10.0)
        assert by["B"][1:] == (1.01, 3.0, 35.3, 60.1, 10.1, 10.1)
        # the mean is of the exact loads, not of the rounded ones
        assert by["A"][0] == pytest.approx((0.5 + 1.004 + 14 + 2.994 + 4) / 11, abs=1e-12)
        assert by["B"][0] == pytest.approx((0.5 + 1.005 + 14 + 2.995 + 4) / 11, abs=1e-12)


def test_the_figures_interpolate_between_rounded_values():
    """Two loads: p10 and p90 interpolate between the rounded values as quantile_cont
    does (2.004 -> 2.00, 3.006 -> 3.01: p10 2.101, p90 2.909), within 0.005 t of
    quantile_cont over the exact ones."""
    con = _cycles([_cycle("A", 0, 2.004, 30000, 5.0), _cycle("A", 1, 3.006, 30000, 5.0)])
    exact = con.execute("SELECT quantile_cont(load, [0.1, 0.9]) FROM cycles").fetchall()[0][0]
    for (got,) in _both(con):
        assert got[2] == pytest.approx(2.101, abs=1e-12)
        assert got[3] == pytest.approx(2.909, abs=1e-12)
        assert abs(exact[0] - got[2]) <= 0.005 and abs(exact[1] - got[3]) <= 0.005


def test_machines_without_loads_distances_or_loading_cycles():
    """A machine whose loading cycles have no load gets no load figures, one without a
    long loading cycle no carry, one without loading cycles no row; in both ways."""
    con = _cycles([_cycle("A", 0, None, 30000, 5.0), _cycle("A", 1, None, 40000, None),
                   _cycle("B", 0, 2.0, 30000, None, "long_loading"),
                   _cycle("C", 0, 2.0, 30000, 3.0, "cleaning")])
    over, counted = _both(con)
    assert over == counted == [("A", None, None, None, 35.0, 39.0, None, 5.0),
                               ("B", 2.0, 2.0, 2.0, 30.0, 30.0, None, None)]


def test_equal_neighbours_and_negative_values():
    """Between two equal values the figure is that value to the last bit (0.07, not
    0.07000000000000002); a negative distance (the wire allows them: a machine that
    backed out further than it drove in) is rounded halves up as any other, -0.16 m to
    -0.2 and -0.15 m to -0.1."""
    con = _cycles([_cycle("A", 0, 0.07, 30000, -0.16), _cycle("A", 1, 0.07, 30000, -0.16),
                   _cycle("B", 0, 1.0, 30000, -0.15)])
    for got in _both(con):
        by = {r[0]: r[1:] for r in got}
        assert by["A"][1:3] == (0.07, 0.07)
        assert by["A"][6] == -0.2 and by["B"][6] == -0.1


def _rounded(x: float | None, unit: int, res: int) -> float | None:
    """x (in units of 1/unit) to the nearest res of those, halves up; in x's units."""
    if x is None:
        return None
    return ((round(x * unit) + res // 2) // res) * res / unit


_QUANTILES = """
    SELECT machine_id, avg(load) AS load_mean, quantile_cont(lr, [0.1, 0.9]) AS load_q,
           quantile_cont(dr, [0.5, 0.9]) AS cycle_q,
           median(rr) FILTER (kind = 'long_loading') AS carry_m_median,
           median(rr) AS r_m_median
    FROM ref WHERE kind LIKE '%loading' GROUP BY machine_id"""


def test_counts_and_cycles_give_quantile_cont_of_the_rounded_values():
    """Over ties, NULLs, one or two values, sizes where (n - 1) q is a float off an
    integer (31: 3.0000000000000004), other kinds in between, a machine's cycles under
    two customers: the figures over the cycles are quantile_cont's and median's over the
    values rounded (here in Python) to the resolution (to the last bit: quantile_cont
    may fuse its interpolation's multiply and add), those from the counts per customer
    the very same (the mean to the last bits, a sum in another order), and all within
    half of the resolution of the figures over the exact values."""
    rnd = random.Random(7)
    rows, ref = [], []
    for m in range(300):
        n = rnd.choice([1, 2, 3, 10, 11, 30, 31, 101, rnd.randint(1, 2000)])
        pool = [rnd.uniform(0, 10) for _ in range(rnd.choice([1, 3, 50, 10**4]))]
        for i in range(n):
            s = T0_US + 40_000_000 * i + rnd.randrange(1_000_000)
            dur = rnd.choice([35_000_000, 12_550_000, rnd.randrange(1_000_000, 90_000_000)])
            load = None if rnd.random() < 0.1 else round(rnd.choice(pool), 3)
            dist = None if rnd.random() < 0.2 else 10 * rnd.choice(pool)
            kind = rnd.choice(["short_loading", "long_loading", "cleaning"])
            name = f"{'AB'[i % 2] if m % 7 == 0 else 'A'}{m}"   # A or B: the customer
            rows.append((name, kind, load, dist, s, s + dur))
            ref.append((f"A{m}", kind, load, _rounded(load, 1000, 10),
                        (dur + 50_000) // 100_000 / 10, _rounded(dist, 1000, 100)))
    con = _cycles(rows)
    con.execute("UPDATE cycles SET machine_id = 'A' || substr(machine_id, 2)").fetchall()
    con.execute("CREATE TABLE ref (machine_id VARCHAR, kind VARCHAR, load DOUBLE, "
                "lr DOUBLE, dr DOUBLE, rr DOUBLE)").fetchall()
    con.executemany("INSERT INTO ref VALUES (?, ?, ?, ?, ?, ?)", ref)
    assert con.execute("SELECT count(DISTINCT customer_id) FROM cycles").fetchall() == [(2,)]
    want = con.execute(f"WITH dist AS ({_QUANTILES}) {_FIGS}").fetchall()
    over, counted = _both(con)
    exact = con.execute(f"WITH dist AS ({_QUANTILES.replace('(lr', '(load')}) {_FIGS}"
                        ).fetchall()
    assert len(over) == len(counted) == len(want) > 250
    interpolated = same = 0
    for a, b, c, e in zip(want, over, counted, exact, strict=True):
        assert b[2:] == c[2:], (b, c)          # bit for bit: the same SQL on the same counts
        assert b[1] is c[1] is None or b[1] == pytest.approx(c[1], rel=1e-12)
        for x, y in zip(a[1:], b[1:], strict=True):
            assert (x is None) == (y is None), (a, b)
            assert x is None or x == pytest.approx(y, rel=1e-12, abs=1e-12), (a, b)
            same += x == y
        interpolated += sum(x is not None and round(x, 2) != x for x in b[2:4])
        assert e[2] is None or abs(e[2] - b[2]) <= 0.005 + 1e-9, (e, b)
        assert e[3] is None or abs(e[3] - b[3]) <= 0.005 + 1e-9, (e, b)
    assert interpolated > 50           # the interpolation itself is compared, not only ranks
    assert same > 0.8 * 7 * len(want)  # most are quantile_cont's very value


def test_the_counts_need_no_memory_per_cycle():
    """The counts group the machines' values at the resolution, not a list of every
    value per machine (quantile_cont's): 4 M loading cycles of 20 machines, nearly every
    duration, load and distance distinct, counted and their figures taken in 64 MB; a
    few thousand counts per machine."""
    con = duckdb.connect()
    con.execute("SET memory_limit = '64MB'").fetchall()
    con.execute("SET threads = 2").fetchall()
    con.execute("""
        CREATE TABLE cycles AS SELECT 'C' AS customer_id, 'M' || (i % 20) AS machine_id,
               ['short_loading', 'long_loading'][1 + i % 2] AS kind,
               ((i * 7919) % 6007) / 1000.0 AS load, ((i * 104729) % 60013) / 1000.0 AS distance,
               make_timestamptz(1_700_000_000_000_000 + i * 200_000_000) AS started_at,
               make_timestamptz(1_700_000_000_000_000 + i * 200_000_000
                                + 25_000_000 + (i * 48271) % 95_000_000) AS ended_at
        FROM range(4000000) t(i)""").fetchall()
    con.execute(f"CREATE TABLE counts AS {counts_select('SELECT * FROM cycles')}").fetchall()
    got = con.execute(f"WITH {dist_from_counts('counts')} SELECT machine_id, load_q, "
                      "cycle_q, r_m_median FROM dist ORDER BY machine_id").fetchall()
    assert len(got) == 20 and got[0][1][0] is not None
    per_machine = con.execute("SELECT max(n) FROM (SELECT machine_id, count(*) AS n "
                              "FROM counts GROUP BY machine_id)").fetchall()[0][0]
    assert per_machine < 3000         # 601 loads, 951 durations, 601 + 601 distances
