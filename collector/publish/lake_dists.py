"""The lake's per-customer counts of the loading cycles' values (``cycle_dists``):
what machine_profile's distributions need (collector/usage/distributions.py), kept by
the export so that the views over a lake read a few thousand rows per machine instead
of every loading cycle.

One file per customer and collector: per machine, figure ``q`` (1 load, 2 cycle
duration, 3 distance of long loading cycles, 4 distance of the other loading cycles)
and value at the documented resolution (``bin``), the cycles ``n`` that have it and,
for the loads, the sum ``s`` of their exact loads; and one row of q 0 (n 0), so that a
customer without loading cycles has a file too. Counts add up: the views sum a
machine's rows across customers and collectors.

Each file counts every cycle of its customer in that collector's part of the lake: its
manifest entry's fingerprint is the sum of the customer's cycles partitions'
fingerprints (``digests``), so the export rewrites it when any of those changes and a
reader uses the counts only when every customer's matches the cycles the manifests list
(otherwise machine_profile counts the cycles, as over the database).

Layout::

    DIR/_internal/cycle_dists/customer_id=<c>/<shard>.parquet
"""

from __future__ import annotations

from collections.abc import Iterable

from collector.usage.distributions import counts_select

__all__ = ["DISTS", "DISTS_VERSION", "DIST_COLUMNS", "digests", "customer_key",
           "dists_select"]

DISTS = "cycle_dists"
#: part of each fingerprint: a release that counts differently rewrites them
DISTS_VERSION = "1"

#: the counts' columns and types (besides customer_id, from the path)
DIST_COLUMNS: list[tuple[str, str]] = [
    ("machine_id", "VARCHAR"), ("q", "INTEGER"), ("bin", "BIGINT"), ("n", "BIGINT"),
    ("s", "DOUBLE")]


def customer_key(partition: str) -> str:
    """The customer's key (``customer_id=<c>``) of a cycles partition's."""
    return partition.split("/", 1)[0]


def digests(partitions: Iterable[tuple[str, str | None]],
            version: str = DISTS_VERSION) -> dict[str, str]:
    """Per customer key: the fingerprint of its counts (or, with the day summaries'
    ``version``, of those), from its cycles partitions' (key, fingerprint) pairs: their
    sum, which is the sum of the rows' hashes (the same however the rows are split into
    partitions), and their number."""
    sums: dict[str, list[int]] = {}
    bad = set()
    for k, h in partitions:
        s = sums.setdefault(customer_key(k), [0, 0])
        if isinstance(h, str) and h.lstrip("-").isdigit():
            s[0] += int(h)
        else:                               # a manifest not written by an export
            bad.add(customer_key(k))
        s[1] += 1
    return {c: "" if c in bad else f"{version}:{n}:{total}"
            for c, (total, n) in sums.items()}


def dists_select(every: bool) -> str:
    """SQL: the counts of the cycles of the customers its one parameter lists (``every``:
    all the database's customers, so no filter), per customer, and for each of them a
    row of q 0 (no cycles), so that a customer without loading cycles has its file too."""
    where = "" if every else " WHERE customer_id IN (SELECT unnest($1::VARCHAR[]))"
    cols = ", ".join(c for c, _ in DIST_COLUMNS)
    return f"""
        SELECT customer_id, {cols} FROM ({counts_select(
            "SELECT customer_id, machine_id, kind, load, distance, started_at, ended_at "
            f"FROM cycles{where}")})
        UNION ALL
        SELECT unnest($1::VARCHAR[]), NULL, 0, NULL, 0, NULL"""
