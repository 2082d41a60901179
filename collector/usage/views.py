"""Usage profiles as DuckDB views over ``cycles`` (and ``machines`` for max_load).

Operating time per machine and day is what the agents measured (``operating``: seconds
with samples, i.e. ignition on, reported per hour), or, for days without such reports
(older agents), the span from the first cycle's start to the last cycle's end;
``unspecified`` is what the identified cycles leave of it. All durations in hours,
loads in tonnes, fuel in litres, distances in metres. Every view is documented in the
docs/database.md, column by column.

Days and weeks are the machine's local ones: its time zone is ``machines.tz`` (an IANA
name; NULL means UTC). A cycle counts on the local calendar day it started, an
operating hour on the local day of the hour's start (shared by its minutes where local
midnight or a clock change falls inside it); a week starts on the local Monday.
Days are floored, never rounded (``CAST`` of a DOUBLE rounds, ``//`` on a DOUBLE is
plain division: tests/test_sql_semantics.py pins both).
"""

from __future__ import annotations

import duckdb

from collector.store.schema import table_ddl, table_names
from collector.usage.distributions import DIST_FROM_CYCLES
from collector.usage.match import load_catalog, recommendations_sql
from collector.usage.tickets import BAND, DRIFT_WINDOW, MIN_TRUCKS, OUTLIER, TIE

__all__ = ["create_views", "view_statements", "local_day", "utc_offset_us",
           "machine_day_sql", "CYCLE_DAYS", "VIEWS", "TRUCK_GAP", "TICKET_VIEWS", "BAND_Z",
           "machine_profile_sql"]

#: the views' tonnage bands are two-sided 90% bands: +-BAND_Z standard deviations of the
#: total, the root-sum-square of its cycles' load_sd (their random errors independent)
BAND_Z = 1.6449

#: s: a longer gap between two short loading cycles means the next truck
TRUCK_GAP = 30


def local_day(ts: str, tz: str = "m.tz") -> str:
    """SQL: the local calendar day of the instant ``ts`` in zone ``tz`` (NULL or 'UTC':
    UTC), as INTEGER days since 1970-01-01. UTC machines take a fast path on the epoch
    seconds, floored; the others go through ICU (``timezone()``: DST-aware)."""
    return (f"CASE WHEN {tz} IS NULL OR {tz} = 'UTC' "
            f"THEN CAST(floor(epoch({ts}) / 86400) AS INTEGER) "
            f"ELSE CAST(CAST(timezone({tz}, {ts}) AS DATE) - DATE '1970-01-01' AS INTEGER) END")


def utc_offset_us(ts: str, tz: str = "m.tz") -> str:
    """SQL: zone ``tz``'s offset from UTC at the instant ``ts``, in microseconds (ICU)."""
    return f"(epoch_us(timezone({tz}, {ts})) - epoch_us({ts}))"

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
    CAST(sum(loads) AS BIGINT)                                   AS loads,
    sum(engine_h)                                                AS engine_h,
    sum(fuel_total)                                              AS fuel_total_l
"""

#: the 90% bands of the totals, from machine_day's (NULL where a day has one): appended
#: at the end of each view that sums machine_day
_BANDS = """
    CASE WHEN count(*) = count(tonnes_band)
         THEN sqrt(sum(tonnes_band * tonnes_band)) END            AS tonnes_band,
    CASE WHEN count(*) = count(tonnes_band)
         THEN sqrt(sum(tonnes_band * tonnes_band)) END / nullif(sum(hours), 0)
                                                                 AS tonnes_per_h_band
"""

#: machine_day's grouping of the cycles per machine and local day (the CTEs c and cd):
#: over a lake with the cycles' day summaries the grouping of those replaces it
#: (collector/publish/lake_days.py)
CYCLE_DAYS = f"""
        c AS (
            SELECT c.customer_id, c.machine_id, c.kind, c.load, c.fuel, c.load_sd,
                   epoch(c.started_at) AS s, epoch(c.ended_at) AS e,
                   {local_day("c.started_at")} AS d
            FROM cycles c LEFT JOIN machines m USING (machine_id)),
        cd AS (
            SELECT customer_id, machine_id, d, (max(e) - min(s)) / 3600 AS span_h,
               coalesce(sum(e - s) FILTER (kind = 'short_loading'), 0) / 3600 AS short_h,
               coalesce(sum(e - s) FILTER (kind = 'long_loading'), 0) / 3600 AS long_h,
               coalesce(sum(e - s) FILTER (kind = 'cleaning'), 0) / 3600 AS cleaning_h,
               coalesce(sum(e - s) FILTER (kind = 'dormant'), 0) / 3600 AS dormant_h,
               count(*) FILTER (kind LIKE '%loading') AS loads,
               coalesce(sum(load), 0) AS tonnes, sum(fuel) AS fuel,
               -- 90% band of tonnes; NULL when a load came without its load_sd (an
               -- agent older than schema 4)
               CASE WHEN count(load) = count(load_sd) FILTER (load IS NOT NULL)
                    THEN {BAND_Z} * sqrt(coalesce(sum(load_sd * load_sd)
                                                  FILTER (load IS NOT NULL), 0)) END
                   AS tonnes_band
            FROM c GROUP BY customer_id, machine_id, d)"""

#: the rest of machine_day: the operating hours per machine and local day, joined. A UTC
#: hour lies on the local day it starts on, unless local midnight falls inside it (a zone
#: off the whole hour: India, Nepal, Iran, Newfoundland, South Australia...) or its
#: offset changes inside it (a clock change, which may cross midnight and back: Goose
#: Bay and St John's changed at 00:01 until 2011): such an hour's seconds, running time
#: and fuel are shared between its local days by its minutes on each (clock changes fall
#: on whole minutes), the logged time taken as spread evenly over the hour
_LAST_US = "o.hour + INTERVAL 3599999999 MICROSECONDS"
_MACHINE_DAY = f"""
        oh AS (
            SELECT o.customer_id, o.machine_id, o.source, o.hour, o.logged_s, o.engine_s,
                   o.fuel_l, m.tz AS tz, {local_day("o.hour")} AS d,
                   CASE WHEN m.tz IS NULL OR m.tz = 'UTC' THEN false
                        ELSE {local_day(_LAST_US)} <> d     -- d: the alias just above
                             OR {utc_offset_us(_LAST_US)} <> {utc_offset_us("o.hour")}
                        END AS odd
            FROM operating o LEFT JOIN machines m USING (machine_id)),
        om AS (
            SELECT customer_id, machine_id, logged_s, engine_s, fuel_l, d, count(*) / 60 AS w
            FROM (SELECT customer_id, machine_id, source, hour, logged_s, engine_s, fuel_l,
                         {local_day("hour + to_minutes(k)", "tz")} AS d
                  FROM (SELECT *, unnest(range(60)) AS k FROM oh WHERE odd))
            GROUP BY customer_id, machine_id, source, hour, logged_s, engine_s, fuel_l, d),
        od AS (
            SELECT customer_id, machine_id, d, sum(logged_s * w) / 3600 AS logged_h,
                   sum(engine_s * w) / 3600 AS engine_h, sum(fuel_l * w) AS fuel_total
            FROM (SELECT customer_id, machine_id, logged_s, engine_s, fuel_l, d, 1.0 AS w
                  FROM oh WHERE NOT odd
                  UNION ALL SELECT * FROM om)
            GROUP BY customer_id, machine_id, d)
        SELECT customer_id, machine_id, DATE '1970-01-01' + d AS day,
               CAST(date_trunc('week', DATE '1970-01-01' + d) AS DATE) AS week,
               coalesce(logged_h, span_h) AS hours,
               coalesce(short_h, 0) AS short_h, coalesce(long_h, 0) AS long_h,
               coalesce(cleaning_h, 0) AS cleaning_h, coalesce(dormant_h, 0) AS dormant_h,
               coalesce(loads, 0) AS loads, coalesce(tonnes, 0) AS tonnes,
               coalesce(fuel, 0) AS fuel, engine_h, coalesce(fuel_total, fuel) AS fuel_total,
               logged_h IS NOT NULL AS measured,
               CASE WHEN cd.d IS NULL THEN 0.0 ELSE tonnes_band END AS tonnes_band
        FROM cd FULL OUTER JOIN od USING (customer_id, machine_id, d)"""


def machine_day_sql(cycle_days: str = CYCLE_DAYS) -> str:
    """SQL of the machine_day view, its per-cycle grouping ``cycle_days`` (CTEs ending in
    one named cd: customer_id, machine_id, d and the day's figures)."""
    return f"WITH {cycle_days},\n{_MACHINE_DAY}"


def machine_profile_sql(dist: str = DIST_FROM_CYCLES) -> str:
    """SQL of the machine_profile view, its distributions from the CTEs ``dist`` (the
    cycles', or over a lake the counts its export keeps: collector/usage/distributions.py)."""
    return f"""
        WITH d AS (SELECT customer_id, machine_id, {_FIGURES}, {_BANDS} FROM machine_day
                   GROUP BY customer_id, machine_id),
        {dist}
        SELECT d.* EXCLUDE (tonnes_band, tonnes_per_h_band),
               dist.load_mean, dist.load_q[1] AS load_p10, dist.load_q[2] AS load_p90,
               dist.load_mean / nullif(m.max_load, 0) AS fill_mean,
               dist.cycle_q[1] AS cycle_s_median, dist.cycle_q[2] AS cycle_s_p90,
               dist.carry_m_median, dist.r_m_median,
               m.model, m.max_load, d.tonnes_band, d.tonnes_per_h_band
        FROM d LEFT JOIN dist USING (machine_id) LEFT JOIN machines m USING (machine_id)"""


VIEWS = {
    # one row per cycle, with the figures profiles are made of
    "cycle_facts": f"""
        SELECT customer_id, machine_id, seq, kind, events, operator,
               DATE '1970-01-01' + d AS day,
               CAST(date_trunc('week', DATE '1970-01-01' + d) AS DATE) AS week,
               started_at, ended_at, duration_s, is_loading, load, fuel, distance, fill,
               load_sd
        FROM (SELECT c.customer_id, c.machine_id, c.seq, c.kind, c.events, c.operator,
                     {local_day("c.started_at")} AS d,
                     c.started_at, c.ended_at,
                     (epoch(c.ended_at) - epoch(c.started_at)) AS duration_s,
                     c.kind LIKE '%loading' AS is_loading,
                     c.load, c.fuel, c.distance,
                     c.load / nullif(m.max_load, 0) AS fill, c.load_sd
              FROM cycles c LEFT JOIN machines m USING (machine_id))""",
    # per machine and local day: the building block of every profile. Computed from the
    # epoch seconds directly (days as integers): over 10 million cycles this is 3x faster
    # than via dates.
    "machine_day": machine_day_sql(),
    # per machine over all its data, with distributions of the loading cycles
    "machine_profile": machine_profile_sql(),
    "customer_profile": f"""
        SELECT customer_id, count(DISTINCT machine_id) AS machines, {_FIGURES}, {_BANDS}
        FROM machine_day GROUP BY customer_id""",
    "machine_week": f"""
        SELECT customer_id, machine_id, week, {_FIGURES}, {_BANDS}
        FROM machine_day GROUP BY customer_id, machine_id, week""",
    "operator_profile": """
        SELECT customer_id, operator, count(DISTINCT machine_id) AS machines,
               count(*) FILTER (is_loading) AS loads, coalesce(sum(load), 0) AS tonnes,
               sum(fuel) AS fuel_l, sum(duration_s) / 3600 AS cycle_h,
               coalesce(sum(load), 0) / nullif(sum(duration_s) / 3600, 0) AS tonnes_per_cycle_h,
               coalesce(sum(load), 0) / nullif(sum(fuel), 0) AS tonnes_per_l,
               avg(load) FILTER (is_loading) AS load_mean
        FROM cycle_facts GROUP BY customer_id, operator""",
    # section 2.1: buckets into one receiver, delimited by the pause when a hauler leaves
    # (any other cycle, or more than TRUCK_GAP seconds between two loading cycles)
    "truck_loads": f"""
        WITH o AS (
            SELECT customer_id, machine_id, seq, kind, started_at, ended_at, load,
                   lag(kind) OVER w AS prev_kind, lag(ended_at) OVER w AS prev_end
            FROM cycles WINDOW w AS (PARTITION BY machine_id ORDER BY seq)),
        t AS (
            SELECT *, sum(CASE WHEN prev_kind IS DISTINCT FROM 'short_loading'
                                 OR epoch(started_at) - epoch(prev_end) > {TRUCK_GAP}
                               THEN 1 ELSE 0 END) OVER (PARTITION BY machine_id ORDER BY seq)
                      AS truck
            FROM o)
        SELECT customer_id, machine_id, truck, min(started_at) AS first_at,
               max(ended_at) AS last_at, count(*) AS buckets, sum(load) AS tonnes,
               stddev_samp(load) AS bucket_sd,
               (epoch(max(ended_at)) - epoch(min(started_at))) / 60 AS loading_min
        FROM t WHERE kind = 'short_loading'
        GROUP BY customer_id, machine_id, truck""",
    # figure 12: loaded distance r in 5 m bins, per machine
    "r_histogram": """
        SELECT customer_id, machine_id, 5 * floor(distance / 5) AS r_from_m,
               count(*) AS cycles
        FROM cycles WHERE kind LIKE '%loading' AND distance IS NOT NULL
        GROUP BY ALL ORDER BY machine_id, r_from_m""",
}


# Weighbridge reconciliation (collector/usage/tickets.py; docs/reconciliation.md).
# A ticket of customer C weighed at T is matched to the truck load of C (and of its
# machine, if the ticket names one) whose last bucket ended latest within
# [T - max_lag_s, T - min_lag_s]; it is ambiguous when the next latest such truck ended
# less than TIE s before that one, and a truck two tickets claim goes to the first
# weighed. A truck counts on the local day of its first bucket.
TICKET_VIEWS = {
    "ticket_matches": f"""
        WITH tr AS (
            SELECT t.*, epoch(t.last_at) AS e, {local_day("t.first_at")} AS d
            FROM truck_loads t LEFT JOIN machines m USING (machine_id)
            WHERE t.customer_id IN (SELECT customer_id FROM tickets)),
        cand AS (
            SELECT k.customer_id, k.ticket_id, k.weighed_at, tr.machine_id, tr.truck, tr.e,
                   row_number() OVER w AS rank, lead(tr.e) OVER w AS next_e,
                   lead(tr.machine_id) OVER w AS next_machine
            FROM tickets k JOIN tr ON tr.customer_id = k.customer_id
                 AND (k.machine_id IS NULL OR tr.machine_id = k.machine_id)
                 AND tr.e >= epoch(k.weighed_at) - k.max_lag_s
                 AND tr.e <= epoch(k.weighed_at) - k.min_lag_s
            WINDOW w AS (PARTITION BY k.customer_id, k.ticket_id
                         ORDER BY tr.e DESC, tr.machine_id, tr.truck)),
        best AS (
            SELECT *, coalesce(e - next_e < {TIE}, false) AS tie FROM cand WHERE rank = 1),
        claim AS (
            SELECT customer_id, ticket_id, row_number() OVER (
                       PARTITION BY machine_id, truck ORDER BY weighed_at, ticket_id) AS claim
            FROM best WHERE NOT tie),
        mt AS (
            SELECT k.customer_id, k.ticket_id, k.weighed_at, k.net_t, k.hauler,
                   k.min_lag_s, k.max_lag_s,
                   CASE WHEN b.ticket_id IS NULL THEN 'no_truck'
                        WHEN b.tie THEN 'ambiguous'
                        WHEN c.claim > 1 THEN 'truck_taken'
                        ELSE 'matched' END AS status,
                   b.machine_id AS candidate_machine, b.truck AS candidate_truck,
                   b.next_machine, b.e - b.next_e AS next_gap_s
            FROM tickets k LEFT JOIN best b USING (customer_id, ticket_id)
                 LEFT JOIN claim c USING (customer_id, ticket_id)),
        j AS (
            SELECT mt.*, tr.machine_id, tr.truck, tr.first_at, tr.last_at, tr.buckets,
                   tr.tonnes AS estimated_t, DATE '1970-01-01' + tr.d AS day,
                   epoch(mt.weighed_at) - tr.e AS lag_s,
                   mt.net_t / nullif(tr.tonnes, 0) AS ratio
            FROM mt LEFT JOIN tr ON mt.status = 'matched'
                 AND tr.machine_id = mt.candidate_machine AND tr.truck = mt.candidate_truck)
        SELECT customer_id, ticket_id, weighed_at, net_t, hauler, status,
               machine_id, truck, day, first_at, last_at, lag_s, buckets, estimated_t, ratio,
               min_lag_s, max_lag_s,
               abs(ratio / median(ratio) OVER (PARTITION BY machine_id, day) - 1)
                   > {OUTLIER} AS outlier,
               CASE status
                   WHEN 'no_truck' THEN 'no truck of the customer ended within the window'
                   WHEN 'ambiguous' THEN 'trucks of ' || candidate_machine || ' and '
                        || next_machine || ' ended ' || round(next_gap_s) || ' s apart'
                   WHEN 'truck_taken' THEN 'truck ' || candidate_truck || ' of '
                        || candidate_machine || ' went to a ticket weighed earlier'
               END AS note
        FROM j""",
    "unmatched_tickets": """
        SELECT customer_id, ticket_id, weighed_at, net_t, hauler, status, note
        FROM ticket_matches WHERE status <> 'matched'""",
    # trucks of a customer with tickets, loaded within the time its tickets cover, that
    # no ticket matched
    "unmatched_trucks": """
        WITH span AS (
            SELECT customer_id, min(epoch(weighed_at) - max_lag_s) AS lo,
                   max(epoch(weighed_at) - min_lag_s) AS hi
            FROM tickets GROUP BY customer_id)
        SELECT t.customer_id, t.machine_id, t.truck, t.first_at, t.last_at, t.buckets,
               t.tonnes
        FROM truck_loads t JOIN span s ON s.customer_id = t.customer_id
             AND epoch(t.last_at) BETWEEN s.lo AND s.hi
        WHERE NOT EXISTS (SELECT 1 FROM ticket_matches k WHERE k.status = 'matched'
                          AND k.machine_id = t.machine_id AND k.truck = t.truck)""",
    # per machine and local day: the ratio ticket/estimate over the matched trucks (the
    # outliers left out), the day's estimated tonnage reconciled by it, and the flag
    "machine_reconciliation": f"""
        WITH tr AS (
            SELECT t.customer_id, t.machine_id, {local_day("t.first_at")} AS d, t.tonnes
            FROM truck_loads t LEFT JOIN machines m USING (machine_id)
            WHERE t.customer_id IN (SELECT customer_id FROM tickets)),
        est AS (
            SELECT customer_id, machine_id, DATE '1970-01-01' + d AS day,
                   count(*) AS trucks, sum(tonnes) AS estimated_t
            FROM tr GROUP BY ALL),
        mt AS (
            SELECT customer_id, machine_id, day, count(*) AS matched,
                   count(*) FILTER (outlier) AS outliers,
                   sum(estimated_t) FILTER (NOT outlier) AS matched_estimated_t,
                   sum(net_t) FILTER (NOT outlier) AS ticketed_t
            FROM ticket_matches WHERE status = 'matched' AND ratio IS NOT NULL
            GROUP BY ALL),
        r AS (
            SELECT e.customer_id, e.machine_id, e.day, e.trucks, e.estimated_t,
                   coalesce(mt.matched, 0) AS matched, coalesce(mt.outliers, 0) AS outliers,
                   coalesce(mt.matched, 0) - coalesce(mt.outliers, 0) AS used,
                   mt.matched_estimated_t, mt.ticketed_t,
                   mt.ticketed_t / nullif(mt.matched_estimated_t, 0) AS ratio
            FROM est e LEFT JOIN mt USING (customer_id, machine_id, day))
        SELECT *, estimated_t * ratio AS reconciled_t, ratio - 1 AS drift,
               coalesce(used >= {MIN_TRUCKS} AND abs(ratio - 1) > {BAND}, false) AS flag
        FROM r""",
    # per matched ticket of a machine, in time order: the ratio over its last
    # DRIFT_WINDOW matched trucks (outliers left out), and the flag on it
    "machine_drift": f"""
        WITH m AS (
            SELECT customer_id, machine_id, ticket_id, weighed_at, net_t, estimated_t,
                   count(*) OVER w AS n, sum(net_t) OVER w / nullif(sum(estimated_t) OVER w, 0)
                       AS ratio
            FROM ticket_matches WHERE status = 'matched' AND NOT outlier
            WINDOW w AS (PARTITION BY machine_id ORDER BY weighed_at, ticket_id
                         ROWS BETWEEN {DRIFT_WINDOW - 1} PRECEDING AND CURRENT ROW))
        SELECT *, coalesce(n >= {MIN_TRUCKS} AND abs(ratio - 1) > {BAND}, false) AS flag
        FROM m""",
}
VIEWS.update(TICKET_VIEWS)


def create_views(con: duckdb.DuckDBPyConnection, temp: bool = False,
                 instead: dict[str, str] | None = None) -> None:
    """Create (or refresh) the views; ``temp`` for a read-only connection, where they
    shadow the stored ones for this session, so a file written by an older collector
    is read with this release's definitions (a table it lacks reads as empty; a
    ``machines`` table without ``tz``, from before time zones, reads as all UTC).
    ``instead``: other definitions of some views (a lake's, over its summaries)."""
    if temp:
        have = table_names(con)
        for name, ddl in table_ddl().items():
            if name not in have and name != "cycles":
                con.execute(ddl.replace("CREATE TABLE", "CREATE TEMP TABLE", 1)).fetchall()
    has_tz = con.execute("SELECT count(*) FROM information_schema.columns WHERE "
                         "table_name = 'machines' AND column_name = 'tz'").fetchall()[0][0]
    # a cycles table from before schema 4 (read-only, or a tenant's copy): no load_sd
    has_sd = con.execute("SELECT count(*) FROM information_schema.columns WHERE "
                         "table_name = 'cycles' AND column_name = 'load_sd'").fetchall()[0][0]
    for stmt in view_statements("TEMP VIEW" if temp else "VIEW", instead, bool(has_tz),
                                bool(has_sd)):
        con.execute(stmt).fetchall()


def view_statements(kind: str = "VIEW", instead: dict[str, str] | None = None,
                    has_tz: bool = True, has_sd: bool = True) -> list[str]:
    """The CREATE statements of every view, in an order that creates each after those
    it reads (``kind``: VIEW or TEMP VIEW): what ``create_views`` runs, and what a lake
    carries as its views.sql (collector/publish/lake_views.py). ``has_tz``/``has_sd``:
    the tables have machines.tz and cycles.load_sd (else read as NULL)."""
    out = []
    for name, sql in VIEWS.items():
        sql = (instead or {}).get(name, sql)
        if not has_tz:
            sql = sql.replace("m.tz", "CAST(NULL AS VARCHAR)")
        if not has_sd:
            sql = sql.replace("c.load_sd", "CAST(NULL AS DOUBLE) AS load_sd")
        out.append(f"CREATE OR REPLACE {kind} {name} AS {sql}")
    out.append(f"CREATE OR REPLACE {kind} recommendations AS "
               + recommendations_sql(load_catalog()))
    return out
