"""The lake's day summaries of the cycles (``cycle_days``): what machine_day needs of
every cycle, summed at export per cycles partition (customer, UTC day), machine and local
day, so that the views over a lake group some hundred thousand rows instead of every
cycle.

Each row sums the cycles of one partition (its UTC ``day``) of one machine that count on
one local day, with the time zone the exporting collector computed that day in (``tz``,
NULL for UTC). Every figure is one machine_day takes apart (counts, minima, maxima and
sums, which add up across partitions to what it computes from the cycles): the views
over the lake group these rows by machine and local day as machine_day groups the
cycles. A machine whose rows were made in another zone than the lake's registry now
gives it (a registry row of another collector, the latest) is grouped from its cycles as
before, so the result is machine_day's either way.

One file per customer and collector, as the counts (lake_dists.py): a few rows per
machine and day, so a file per cycles partition would be mostly its footer. Its manifest
entry's fingerprint sums those of the rows with their zone (``zh``), and ``cycles`` is
the fingerprint of the customer's cycles it sums (``digests`` of their partitions'); a
reader uses the summaries only where every customer's matches the cycles the manifests
list.

Layout::

    DIR/_internal/cycle_days/customer_id=<c>/<shard>.parquet
"""

from __future__ import annotations

from collector.usage.views import BAND_Z, local_day

__all__ = ["DAYS", "DAYS_VERSION", "DAY_COLUMNS", "days_select", "lake_cycle_days"]

DAYS = "cycle_days"
#: part of each fingerprint: a release that sums differently rewrites them (1: a file
#: per cycles partition)
DAYS_VERSION = "2"

#: the summary's columns and types (besides customer_id, from the path)
DAY_COLUMNS: list[tuple[str, str]] = [
    ("day", "DATE"), ("machine_id", "VARCHAR"), ("local_day", "DATE"), ("tz", "VARCHAR"),
    ("cycles", "BIGINT"), ("s_min", "DOUBLE"), ("e_max", "DOUBLE"),
    ("short_s", "DOUBLE"), ("long_s", "DOUBLE"), ("cleaning_s", "DOUBLE"),
    ("dormant_s", "DOUBLE"), ("loads", "BIGINT"), ("tonnes", "DOUBLE"), ("fuel", "DOUBLE"),
    ("n_load", "BIGINT"), ("n_load_sd", "BIGINT"), ("sd2", "DOUBLE")]

#: each figure over a set of cycles: as an aggregate at export, as one cycle's value
#: (the cycles of a machine read from the cycles themselves)
_FIGURES = {
    "cycles": ("count(*)", "1"),
    "s_min": ("min(s)", "s"),
    "e_max": ("max(e)", "e"),
    "short_s": ("sum(e - s) FILTER (kind = 'short_loading')",
                "CASE WHEN kind = 'short_loading' THEN e - s END"),
    "long_s": ("sum(e - s) FILTER (kind = 'long_loading')",
               "CASE WHEN kind = 'long_loading' THEN e - s END"),
    "cleaning_s": ("sum(e - s) FILTER (kind = 'cleaning')",
                   "CASE WHEN kind = 'cleaning' THEN e - s END"),
    "dormant_s": ("sum(e - s) FILTER (kind = 'dormant')",
                  "CASE WHEN kind = 'dormant' THEN e - s END"),
    "loads": ("count(*) FILTER (kind LIKE '%loading')",
              "CASE WHEN kind LIKE '%loading' THEN 1 ELSE 0 END"),
    "tonnes": ("sum(load)", "load"),
    "fuel": ("sum(fuel)", "fuel"),
    "n_load": ("count(load)", "CASE WHEN load IS NOT NULL THEN 1 ELSE 0 END"),
    "n_load_sd": ("count(load_sd) FILTER (load IS NOT NULL)",
                  "CASE WHEN load IS NOT NULL AND load_sd IS NOT NULL THEN 1 ELSE 0 END"),
    "sd2": ("sum(load_sd * load_sd) FILTER (load IS NOT NULL)",
            "CASE WHEN load IS NOT NULL THEN load_sd * load_sd END"),
}


def days_select(src: str, hashed: str) -> str:
    """SQL: the summaries of the cycles ``src`` (the export's SELECT of the cycles, with
    day, local_day and zone), one row per customer, day, machine, local day and zone,
    each with what the fingerprints of its partition are summed from (``n`` cycles, the
    sum ``h`` of their hashes of ``hashed``, ``zh`` of those with the zone): the export
    reads the cycles once for both."""
    figures = ", ".join(f"CAST({agg} AS {t}) AS {c}" for c, t in DAY_COLUMNS
                        if c in _FIGURES for agg in [_FIGURES[c][0]])
    return f"""
        SELECT customer_id, day, machine_id, local_day, zone AS tz, {figures},
               count(*) AS n, sum(h) AS h, sum(hash(h, zone)) AS zh
        FROM (SELECT customer_id, day, machine_id, local_day, zone, kind, load, fuel,
                     load_sd, epoch(started_at) AS s, epoch(ended_at) AS e,
                     hash({hashed}) AS h FROM ({src}) s)
        GROUP BY customer_id, day, machine_id, local_day, zone"""


def lake_cycle_days() -> str:
    """machine_day's CTEs c and cd over a lake with summaries: their rows where they
    were made in the zone the registry gives, the cycles of the other machines."""
    one = ", ".join(f"{_FIGURES[c][1]} AS {c}" for c, _ in DAY_COLUMNS if c in _FIGURES)
    cols = ", ".join(c for c, _ in DAY_COLUMNS if c in _FIGURES)
    return f"""
        stale AS (   -- machines whose summaries used another zone than the registry's
            SELECT DISTINCT a.machine_id FROM {DAYS} a LEFT JOIN machines m USING (machine_id)
            WHERE a.tz IS DISTINCT FROM m.tz),
        c AS (
            SELECT customer_id, machine_id,
                   CAST(local_day - DATE '1970-01-01' AS INTEGER) AS d, {cols}
            FROM {DAYS} WHERE machine_id NOT IN (SELECT machine_id FROM stale)
            UNION ALL
            SELECT customer_id, machine_id, d, {one}
            FROM (SELECT c.customer_id, c.machine_id, c.kind, c.load, c.fuel, c.load_sd,
                         epoch(c.started_at) AS s, epoch(c.ended_at) AS e,
                         {local_day("c.started_at")} AS d
                  FROM cycles c LEFT JOIN machines m USING (machine_id)
                  WHERE c.machine_id IN (SELECT machine_id FROM stale))),
        cd AS (
            SELECT customer_id, machine_id, d, (max(e_max) - min(s_min)) / 3600 AS span_h,
               coalesce(sum(short_s), 0) / 3600 AS short_h,
               coalesce(sum(long_s), 0) / 3600 AS long_h,
               coalesce(sum(cleaning_s), 0) / 3600 AS cleaning_h,
               coalesce(sum(dormant_s), 0) / 3600 AS dormant_h,
               CAST(sum(loads) AS BIGINT) AS loads,
               coalesce(sum(tonnes), 0) AS tonnes, sum(fuel) AS fuel,
               CASE WHEN sum(n_load) = sum(n_load_sd)
                    THEN {BAND_Z} * sqrt(coalesce(sum(sd2), 0)) END AS tonnes_band
            FROM c GROUP BY customer_id, machine_id, d)"""
