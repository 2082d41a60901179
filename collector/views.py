"""Usage profiles as DuckDB views over ``cycles`` (and ``machines`` for max_load).

Operating time is taken as the span from the first cycle's start to the last cycle's
end, per machine and day; ``unspecified`` is what the identified cycles leave of it.
(Agents report cycles only; time the machine ran outside any day's first and last cycle
is not counted.) All durations in hours, loads in tonnes, fuel in litres, distances in
metres. Every view is documented in the README, column by column.
"""

from __future__ import annotations

import duckdb

__all__ = ["create_views", "VIEWS"]

_FIGURES = """
    sum(hours)                                                   AS operating_h,
    sum(short_h)                                                 AS short_loading_h,
    sum(long_h)                                                  AS long_loading_h,
    sum(cleaning_h)                                              AS cleaning_h,
    sum(dormant_h)                                               AS dormant_h,
    greatest(sum(hours) - sum(short_h + long_h + cleaning_h + dormant_h), 0)
                                                                 AS unspecified_h,
    sum(short_h) / nullif(sum(hours), 0)                         AS short_share,
    sum(long_h) / nullif(sum(hours), 0)                          AS long_share,
    sum(cleaning_h) / nullif(sum(hours), 0)                      AS cleaning_share,
    sum(dormant_h) / nullif(sum(hours), 0)                       AS idle_share,
    sum(long_h) / nullif(sum(short_h + long_h), 0)               AS long_of_loading,
    sum(loads) / nullif(sum(hours), 0)                           AS loads_per_h,
    sum(tonnes) / nullif(sum(hours), 0)                          AS tonnes_per_h,
    sum(tonnes) / nullif(sum(fuel), 0)                           AS tonnes_per_l,
    sum(fuel) / nullif(sum(hours), 0)                            AS fuel_per_h,
    sum(tonnes)                                                  AS tonnes,
    sum(fuel)                                                    AS fuel_l,
    CAST(sum(loads) AS BIGINT)                                   AS loads
"""

VIEWS = {
    # one row per cycle, with the figures profiles are made of
    "cycle_facts": """
        SELECT c.customer_id, c.machine_id, c.seq, c.kind, c.operator,
               CAST(timezone('UTC', c.started_at) AS DATE) AS day,
               CAST(date_trunc('week', timezone('UTC', c.started_at)) AS DATE) AS week,
               c.started_at, c.ended_at,
               (epoch(c.ended_at) - epoch(c.started_at)) AS duration_s,
               c.kind LIKE '%loading' AS is_loading,
               c.load, c.fuel, c.distance,
               c.load / nullif(m.max_load, 0) AS fill
        FROM cycles c LEFT JOIN machines m USING (machine_id)""",
    # per machine and day: the building block of every profile
    "machine_day": """
        SELECT customer_id, machine_id, day, any_value(week) AS week,
               (epoch(max(ended_at)) - epoch(min(started_at))) / 3600 AS hours,
               coalesce(sum(duration_s) FILTER (kind = 'short_loading'), 0) / 3600 AS short_h,
               coalesce(sum(duration_s) FILTER (kind = 'long_loading'), 0) / 3600 AS long_h,
               coalesce(sum(duration_s) FILTER (kind = 'cleaning'), 0) / 3600 AS cleaning_h,
               coalesce(sum(duration_s) FILTER (kind = 'dormant'), 0) / 3600 AS dormant_h,
               count(*) FILTER (is_loading) AS loads,
               coalesce(sum(load), 0) AS tonnes, sum(fuel) AS fuel
        FROM cycle_facts GROUP BY customer_id, machine_id, day""",
    # per machine over all its data, with distributions of the loading cycles
    "machine_profile": f"""
        WITH d AS (SELECT customer_id, machine_id, {_FIGURES} FROM machine_day
                   GROUP BY customer_id, machine_id),
        dist AS (
            SELECT machine_id,
                   avg(load) FILTER (is_loading) AS load_mean,
                   quantile_cont(load, 0.1) FILTER (is_loading) AS load_p10,
                   quantile_cont(load, 0.9) FILTER (is_loading) AS load_p90,
                   avg(fill) FILTER (is_loading) AS fill_mean,
                   median(duration_s) FILTER (is_loading) AS cycle_s_median,
                   quantile_cont(duration_s, 0.9) FILTER (is_loading) AS cycle_s_p90,
                   median(distance) FILTER (kind = 'long_loading') AS carry_m_median,
                   median(distance) FILTER (is_loading) AS r_m_median
            FROM cycle_facts GROUP BY machine_id)
        SELECT d.*, dist.* EXCLUDE (machine_id), m.model, m.max_load
        FROM d JOIN dist USING (machine_id) LEFT JOIN machines m USING (machine_id)""",
    "customer_profile": f"""
        SELECT customer_id, count(DISTINCT machine_id) AS machines, {_FIGURES}
        FROM machine_day GROUP BY customer_id""",
    "machine_week": f"""
        SELECT customer_id, machine_id, week, {_FIGURES}
        FROM machine_day GROUP BY customer_id, machine_id, week""",
    "operator_profile": """
        SELECT customer_id, operator, count(DISTINCT machine_id) AS machines,
               count(*) FILTER (is_loading) AS loads, coalesce(sum(load), 0) AS tonnes,
               sum(fuel) AS fuel_l, sum(duration_s) / 3600 AS cycle_h,
               coalesce(sum(load), 0) / nullif(sum(duration_s) / 3600, 0) AS tonnes_per_cycle_h,
               coalesce(sum(load), 0) / nullif(sum(fuel), 0) AS tonnes_per_l,
               avg(load) FILTER (is_loading) AS load_mean
        FROM cycle_facts GROUP BY customer_id, operator""",
    # figure 12: loaded distance r in 5 m bins, per machine
    "r_histogram": """
        SELECT customer_id, machine_id, 5 * floor(distance / 5) AS r_from_m,
               count(*) AS cycles
        FROM cycle_facts WHERE is_loading AND distance IS NOT NULL
        GROUP BY ALL ORDER BY machine_id, r_from_m""",
}


def create_views(con: duckdb.DuckDBPyConnection) -> None:
    for name, sql in VIEWS.items():
        con.execute(f"CREATE OR REPLACE VIEW {name} AS {sql}").fetchall()
