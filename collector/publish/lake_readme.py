"""The README.md every export writes at the lake's root: what each folder holds, its
columns (generated from this release's tables, each described here: tests/test_lake.py
fails when a column has no description), the partitioning, the units, and how to create
the views (views.sql, lake_views.py). It stands alone: it names no file of the project.
"""

from __future__ import annotations

from collector.publish.lake_files import INTERNAL, LAKE_TABLES, NULL_PARTITION, pattern

__all__ = ["COLUMNS", "TABLE_ROWS", "VIEW_ROWS", "readme"]

#: per lake table and column: (unit, meaning); customer_id and day come from the path
COLUMNS: dict[str, dict[str, tuple[str, str]]] = {
    "machines": {
        "machine_id": ("", "the machine's id"),
        "customer_id": ("", "the customer it registered under (from the folder name)"),
        "model": ("", "the machine's model, as its agent reports it"),
        "max_load": ("t", "rated payload of its bucket"),
        "software": ("", "the on-board agent's software version"),
        "first_seen": ("UTC", "its agent's first hello"),
        "last_seen": ("UTC", "its agent's latest hello"),
        "tz": ("", "the machine's IANA time zone (e.g. Europe/Stockholm); NULL means UTC"),
        "oem_name": ("", "the maker; NULL unknown"),
        "serial_number": ("", "the maker's serial number; NULL unknown"),
        "pin": ("", "product identification number (ISO 10261); NULL unknown"),
    },
    "operating": {
        "customer_id": ("", "the machine's customer (from the folder name)"),
        "machine_id": ("", "the machine"),
        "source": ("", "who measured it: a replayed log by its content hash, a live run "
                       "by its start"),
        "hour": ("UTC", "the start of the UTC hour the row covers"),
        "logged_s": ("s", "seconds of that hour with samples (ignition on)"),
        "engine_s": ("s", "seconds of that hour with the engine running"),
        "fuel_l": ("l", "fuel used in that hour"),
        "received_at": ("UTC", "when the collector stored it"),
    },
    "cycles": {
        "customer_id": ("", "the customer operating the machine (from the folder name)"),
        "machine_id": ("", "the machine"),
        "seq": ("", "the cycle's sequence number on that machine (unique per machine)"),
        "kind": ("", "short_loading, long_loading, cleaning or dormant (or a site's own "
                     "kind)"),
        "started_at": ("UTC", "start of the cycle (its first event)"),
        "ended_at": ("UTC", "end of the cycle (the event after its last)"),
        "events": ("", "the cycle's events as letters, e.g. flbfub: f and b a turn to "
                       "driving forward and backward, l the bucket loading, u unloading, "
                       "d the machine falling still (dormant), a moving again"),
        "distance": ("m", "loaded distance driven (signed); loading cycles, else NULL"),
        "load": ("t", "estimated bucket load; loading cycles, else NULL"),
        "fuel": ("l", "fuel used in the cycle"),
        "edits": ("", "events added or left out to match the cycle's pattern"),
        "operator": ("", "the operator at its first event; NULL unknown"),
        "received_at": ("UTC", "when the collector stored it"),
        "load_sd": ("t", "one standard deviation of load; NULL from older agents"),
        "local_day": ("", "the calendar day of its start in the machine's time zone "
                          "(the day the views count it on; in the files only)"),
    },
    "tickets": {
        "customer_id": ("", "the customer the load was for (from the folder name)"),
        "ticket_id": ("", "the weighbridge's ticket number"),
        "weighed_at": ("UTC", "when the truck was weighed"),
        "net_t": ("t", "net weight, as the weighbridge weighed it"),
        "hauler": ("", "the truck or hauling firm; NULL not given"),
        "machine_id": ("", "the loader, where the scale records it; NULL not given"),
        "min_lag_s": ("s", "the matching window: the truck's last bucket ended at least "
                           "this long before weighed_at ..."),
        "max_lag_s": ("s", "... and at most this long"),
        "source": ("", "the file the ticket was imported from"),
        "imported_at": ("UTC", "when it was imported"),
    },
}

#: per lake table: what one row is, and the column whose UTC day partitions it
TABLE_ROWS = {
    "machines": "one row per machine and collector that registered it (the view keeps a "
                "machine's latest: its greatest last_seen)",
    "operating": "one row per machine, source and UTC hour the machine reported; "
                 "partitioned by the UTC day of hour",
    "cycles": "one row per work cycle of a machine; partitioned by the UTC day of "
              "started_at",
    "tickets": "one row per weighbridge ticket imported; partitioned by the UTC day of "
               "weighed_at",
}

#: the views views.sql creates: what one row is
VIEW_ROWS = {
    "cycle_facts": "one per cycle, with its local day and week, duration_s (s), is_loading "
                   "and fill (load / max_load, 0-1)",
    "machine_day": "one per machine and local day: hours (operating hours, measured or the "
                   "cycles' span), short_h, long_h, cleaning_h, dormant_h (h), loads, "
                   "tonnes (t), fuel (l), engine_h, fuel_total, measured, tonnes_band",
    "machine_profile": "one per machine over all its data: hours and shares of each kind, "
                       "loads, tonnes, tonnes_per_h, fuel_per_h, load p10/p90, cycle time "
                       "median/p90 (s), median distances (m), model, max_load, 90% bands",
    "machine_week": "one per machine and local week (Monday first): as machine_profile's "
                    "sums",
    "customer_profile": "one per customer: its machines and the same sums",
    "operator_profile": "one per customer and operator: loads, tonnes, fuel, cycle hours",
    "r_histogram": "one per machine and 5 m bin of the loaded distance: the loading cycles",
    "truck_loads": "one per truck loaded: consecutive short loading cycles with no pause "
                   "over 30 s; buckets, tonnes, loading_min",
    "recommendations": "one per machine and recommended configuration option",
    "ticket_matches": "one per ticket: the truck load it was matched to (status matched, "
                      "ambiguous, no_truck or truck_taken), estimated_t, ratio",
    "unmatched_tickets": "one per ticket not matched, with why",
    "unmatched_trucks": "one per truck load no ticket matched, within the tickets' time",
    "machine_reconciliation": "one per machine and local day with tickets: trucks, "
                              "estimated_t, ticketed_t, ratio, reconciled_t, drift, flag",
    "machine_drift": "one per matched ticket in time order per machine: the running ratio "
                     "ticket/estimate and its flag",
}


def _glob(table: str) -> str:
    return f"{table}/{pattern(table)}"


def readme() -> str:
    """The lake's README.md."""
    out = [_INTRO]
    for t in LAKE_TABLES:
        rows = TABLE_ROWS[t][0].upper() + TABLE_ROWS[t][1:]
        out.append(f"### {t}/\n\n{rows}. Files: `{_glob(t)}`.\n\n"
                   "| column | unit | meaning |\n| --- | --- | --- |\n")
        out.extend(f"| {c} | {u} | {m} |\n" for c, (u, m) in COLUMNS[t].items())
        if LAKE_TABLES[t] is not None:
            out.append("| day | | the UTC calendar day of the partition (from the folder "
                       "name) |\n")
        out.append("\n")
    out.append(_VIEWS)
    out.extend(f"| {v} | {m} |\n" for v, m in VIEW_ROWS.items())
    out.append(_REST)
    return "".join(out)


_INTRO = f"""\
# Fleet lake

The usage data of a fleet of wheel loaders, as Parquet files that DuckDB, Spark, Trino,
Arrow or Polars read directly: the machines, their operating hours, their work cycles
and the weighbridge tickets. Each office collector keeps its own part of it up to date
(its files are named by its 12-hex-digit shard), so the same folders may hold files of
several collectors; together they are the fleet.

## Views: start here

`views.sql` creates the tables below as views (exactly one row per machine in
`machines`, every column typed) and the usage views over them (`machine_profile` and the
rest, listed below), in one go. Its paths are relative to this folder:

```
cd LAKE && duckdb -cmd ".read views.sql"          # DuckDB's command line
```

```python
import duckdb                                      # Python: only the duckdb package
con = duckdb.connect()
con.execute("SET file_search_path = '/path/to/LAKE'")   # or run from the lake's folder
con.execute(open("/path/to/LAKE/views.sql").read())
con.sql("SELECT * FROM machine_profile").show()
```

A path is resolved when a view is queried: a DuckDB database that keeps the views reads
the lake of the session's folder or `file_search_path`, so the lake can be moved or
copied. With many files, `SET parquet_metadata_cache = true` first saves reading each
file's footer again for every view.

## Units and time

Hours in h, loads and weights in t (tonnes), fuel in l (litres), distances in m, columns
ending in `_s` in seconds, shares and fill 0-1. Every timestamp is an instant in UTC
(Parquet timestamps adjusted to UTC). The views count days and weeks in each machine's
own time zone (`machines.tz`; NULL is UTC): a cycle on the local day it started, an
operating hour on the local day it started. The folders' `day` is the UTC day instead,
so a time zone set later moves no file.

## Tables

Hive-partitioned: a folder `customer_id=<customer>` per customer and, below it,
`day=<YYYY-MM-DD>` per UTC day, one file per collector in each (`<shard>.parquet`);
`customer_id` and `day` are in the folder names, not in the files. Read them as text (a
customer named like a date stays text), e.g. in DuckDB:

```sql
SELECT * FROM read_parquet('LAKE/cycles/*/*/*.parquet', hive_partitioning = true,
                           hive_types = {{'customer_id': VARCHAR, 'day': DATE}});
```

Every table has a file even when it has no rows: a collector without any of its rows
writes an empty file with its columns under `customer_id={NULL_PARTITION}`
(the partition value every Hive reader reads as NULL), so no glob of a table finds
nothing. Read each table with its own glob: `LAKE/<table>/**/*.parquet` reads one
table whatever its depth; a glob over the whole lake (`LAKE/**/*.parquet`) mixes the
tables, whose columns differ.

"""

_VIEWS = """\
## The views (views.sql)

Each view's columns, with their types: `DESCRIBE <view>` once the views are created.

| view | rows |
| --- | --- |
"""

_REST = f"""\

Loading cycles are short_loading and long_loading, split by the loaded distance driven
(a truck loaded next to the pile, or the load carried further); `hours` is the
operating time, measured by the machine (ignition on) or, for a day without such
reports, the span of its cycles; tonnes are
estimated from the lift pressure. A `_band` column is a two-sided 90% band (value +-
band; NULL where a load came without its standard deviation).

## Other folders

- `{INTERNAL}/`: the collectors' own pre-computed summaries, which their own query
  command uses to answer the views faster when it can prove them current. Not for
  analysis: the views above give the same figures from the tables.
- `_manifests/`: per collector, the files it wrote, their rows and fingerprints (JSON).
- `_staging/`: files being written, moved into place whole when done (briefly there).

Spark, Hive and Trino skip folders starting with `_`; DuckDB's `**` does not.
"""
