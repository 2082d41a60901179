"""machine_profile's distributions of the loading cycles: load p10/p90, cycle time
median/p90, the median carry (long loading cycles' r) and the median r of all loading
cycles, each over the values at a fixed resolution (``RESOLUTION``), and the mean of
the exact loads.

The resolution: loads to the nearest 10 kg, durations to the nearest 0.1 s, distances
to the nearest 0.1 m (halves up; a load or distance first to the kg or mm, as the agent
reports them; a duration from the exact microseconds). Rounding is monotone, so every
order statistic, and each interpolation between two, is within half of it of the figure
over the exact values: well below what the figures resolve (a bucket's load_sd is
0.05-0.15 t). It bounds what the distributions need: a machine has a few thousand values
at that resolution whatever its number of cycles, where at the agent's precision (kg,
ms, mm) nearly every one is distinct.

One computation from counts per machine, figure and value (``dist_from_counts``): over
the database those are counted from its cycles (``DIST_FROM_CYCLES``), over a lake they
are the counts its export keeps per customer (collector/publish/lake_dists.py), so both
give the same figures to the last bit (the mean: to the last bits, a sum in another
order). The order statistics are found by running counts, interpolated as DuckDB's
quantile_cont and median interpolate for a DOUBLE: position h = (n - 1) p, lo and hi
the values at floor(h) and ceil(h), lo (1 - d) + hi d with d = h - floor(h) (lo itself
where h is whole); quantile_cont's own result can differ in the last bit (it may fuse a
multiplication and an addition: tests/test_distributions.py).

The counts' figures ``q``: 1 loads (t, the bin's sum of exact loads in ``s``), 2 cycle
durations (s), 3 distances of long loading cycles, 4 distances of the other loading
cycles (m); their bins are integers (``bin`` / BIN_DIVISOR[q] is the value).
"""

from __future__ import annotations

__all__ = ["RESOLUTION", "BIN_DIVISOR", "DIST_FROM_CYCLES", "dist_from_counts", "counts_select"]

#: the values' resolution (their unit's fraction), as documented in docs/database.md
RESOLUTION = {"load_t": 0.01, "cycle_s": 0.1, "distance_m": 0.1}
#: q -> the divisor that turns a bin into its value
BIN_DIVISOR = {1: 100, 2: 10, 3: 10, 4: 10, 5: 10}

#: the order statistics are found in two steps: the block of _BLOCK bins holding each,
#: then the value in it (running counts over a few blocks, not over every value)
_BLOCK = 32

#: a loading cycle's bins (columns load, distance, started_at, ended_at)
_LB = "CAST(floor((round(load * 1000) + 5) / 10) AS BIGINT)"
_DB = "CAST(floor((epoch_us(ended_at) - epoch_us(started_at) + 50000) / 100000) AS BIGINT)"
_RB = "CAST(floor((round(distance * 1000) + 50) / 100) AS BIGINT)"

def _at(h: str) -> str:
    """SQL: the interpolated value at position ``h`` from the value at floor(h) (lo_h)
    and at ceil(h) (hi_h), as quantile_cont computes it for a DOUBLE (two equal values:
    that value, where the formula may miss it in the last bit)."""
    return (f"CASE WHEN floor({h}) = ceil({h}) OR lo_{h} = hi_{h} THEN lo_{h} "
            f"ELSE lo_{h} * (1.0 - ({h} - floor({h}))) + hi_{h} * ({h} - floor({h})) END")


def dist_from_counts(counts: str) -> str:
    """The CTE ``dist`` (as DIST_FROM_CYCLES) from the table ``counts``: machine_id, q,
    bin, n (cycles), s (for q = 1: the sum of their exact loads), rows of one machine
    and value in several (customers, collectors) added up."""
    return f"""qv AS (     -- q 5: the distances of every loading cycle (3 and 4)
            SELECT machine_id, q, bin, bin / (CASE q WHEN 1 THEN {BIN_DIVISOR[1]}
                                              ELSE {BIN_DIVISOR[2]} END) AS v,
                   sum(n) AS n, sum(s) AS s
            FROM (SELECT machine_id, unnest(CASE q WHEN 3 THEN [3, 5] WHEN 4 THEN [5]
                                                ELSE [q] END) AS q, bin, n, s
                  FROM {counts} WHERE q BETWEEN 1 AND 4)
            GROUP BY machine_id, q, bin),
        tot AS (    -- per machine and figure: the positions wanted, ha (p10 or median)
                    -- and hb (p90), from m, the number of cycles less one
            SELECT machine_id, q, sum(s) / sum(n) AS mean,
                   CAST(sum(n) - 1 AS DOUBLE) * (CASE q WHEN 1 THEN 0.1 ELSE 0.5 END)::DOUBLE
                       AS ha,
                   CAST(sum(n) - 1 AS DOUBLE) * 0.9::DOUBLE AS hb
            FROM qv GROUP BY machine_id, q),
        want AS (   -- the ranks (from 0) of the values wanted: at floor and ceil of each
            SELECT machine_id, q, unnest([1, 2, 3, 4]) AS w,
                   CAST(unnest([floor(ha), ceil(ha), floor(hb), ceil(hb)]) AS BIGINT) AS r
            FROM tot),
        coarse AS ( -- the counts in blocks of {_BLOCK} bins, those before each block (b0)
            SELECT *, sum(n) OVER (PARTITION BY machine_id, q ORDER BY k
                                   ROWS UNBOUNDED PRECEDING) - n AS b0
            FROM (SELECT machine_id, q, CAST(floor(bin / {_BLOCK}) AS BIGINT) AS k, sum(n) AS n
                  FROM qv GROUP BY ALL)),
        hit AS (    -- the block of each rank, and the rank within it
            SELECT w.machine_id, w.q, w.w, c.k, w.r - c.b0 AS o
            FROM want w JOIN coarse c ON c.machine_id = w.machine_id AND c.q = w.q
                 AND w.r >= c.b0 AND w.r < c.b0 + c.n),
        fine AS (   -- the values of those blocks, c: the cycles up to each in its block
            SELECT machine_id, q, k, v, sum(n) OVER (PARTITION BY machine_id, q, k ORDER BY v
                                                     ROWS UNBOUNDED PRECEDING) AS c
            FROM (SELECT *, CAST(floor(bin / {_BLOCK}) AS BIGINT) AS k FROM qv)
            WHERE (machine_id, q, k) IN (SELECT (machine_id, q, k) FROM hit)),
        val AS (
            SELECT h.machine_id, h.q, h.w, min(f.v) AS v
            FROM hit h JOIN fine f ON f.machine_id = h.machine_id AND f.q = h.q
                 AND f.k = h.k AND f.c > h.o
            GROUP BY h.machine_id, h.q, h.w),
        pick AS (
            SELECT t.machine_id, t.q, t.mean, t.ha, t.hb,
                   any_value(v.v) FILTER (v.w = 1) AS lo_ha,
                   any_value(v.v) FILTER (v.w = 2) AS hi_ha,
                   any_value(v.v) FILTER (v.w = 3) AS lo_hb,
                   any_value(v.v) FILTER (v.w = 4) AS hi_hb
            FROM tot t JOIN val v USING (machine_id, q)
            GROUP BY t.machine_id, t.q, t.mean, t.ha, t.hb),
        qs AS (SELECT machine_id, q, mean, {_at("ha")} AS a, {_at("hb")} AS b FROM pick),
        dist AS (
            SELECT machine_id, any_value(mean) FILTER (q = 1) AS load_mean,
                   CASE WHEN count(*) FILTER (q = 1) > 0
                        THEN [any_value(a) FILTER (q = 1), any_value(b) FILTER (q = 1)]
                   END AS load_q,
                   [any_value(a) FILTER (q = 2), any_value(b) FILTER (q = 2)] AS cycle_q,
                   any_value(a) FILTER (q = 3) AS carry_m_median,
                   any_value(a) FILTER (q = 5) AS r_m_median
            FROM qs GROUP BY machine_id)"""


def counts_select(src: str, by: str = "customer_id, ") -> str:
    """SQL: the counts of ``dist_from_counts`` per customer_id, of the cycles ``src``
    (with customer_id, machine_id, kind, load, distance, started_at, ended_at). Each
    figure is grouped on its own (three tables of a third of the values each group
    faster than one of them all)."""
    return f"""
        WITH l AS NOT MATERIALIZED (SELECT * FROM ({src}) s WHERE kind LIKE '%loading')
        SELECT {by}machine_id, 1 AS q, {_LB} AS bin, count(*) AS n, sum(load) AS s
        FROM l WHERE load IS NOT NULL GROUP BY {by}machine_id, bin
        UNION ALL
        SELECT {by}machine_id, 2, {_DB} AS bin, count(*), NULL FROM l
        GROUP BY {by}machine_id, bin
        UNION ALL
        SELECT {by}machine_id, CASE WHEN kind = 'long_loading' THEN 3 ELSE 4 END AS q,
               {_RB} AS bin, count(*), NULL
        FROM l WHERE distance IS NOT NULL GROUP BY {by}machine_id, q, bin"""


#: the CTEs ending in ``dist`` over the cycles: machine_id, load_mean, load_q [p10,
#: p90], cycle_q [median, p90], carry_m_median, r_m_median (a machine without loading
#: cycles: no row)
DIST_FROM_CYCLES = (f"cycle_counts AS ({counts_select('SELECT * FROM cycles', by='')}),\n"
                    f"        {dist_from_counts('cycle_counts')}")
