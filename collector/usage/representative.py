"""The most typical cycle of a customer and kind: the medoid on duration, loaded distance
r and bucket load (each scaled by its interquartile range), for development engineers
who want to simulate what the customer really does."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from shared import wire

__all__ = ["representative", "MAX_CANDIDATES"]

MAX_CANDIDATES = 3000   # the medoid is O(n^2): a deterministic spread sample beyond this


def _none_of(query: Callable[[str], wire.SqlResult], customer: str, kind: str) -> str:
    """Why there is no cycle to pick, naming the kinds the customer's cycles have."""
    esc = customer.replace("'", "''")
    res = query("SELECT kind, count(*) FROM cycle_facts "
                f"WHERE customer_id = '{esc}' GROUP BY 1 ORDER BY 1")
    if res.error or not res.rows:
        return f"customer {customer!r} has no cycles"
    have = ", ".join(f"{k} ({n})" for k, n in res.rows)
    return f"no {kind} cycles of customer {customer!r}; its cycles' kinds: {have}"


def representative(query: Callable[[str], wire.SqlResult], customer: str, kind: str) -> dict:
    esc, kesc = customer.replace("'", "''"), kind.replace("'", "''")
    res = query("SELECT machine_id, seq, started_at, duration_s, distance, load, events "
                f"FROM cycle_facts WHERE customer_id = '{esc}' AND kind = '{kesc}' "
                "ORDER BY machine_id, seq")
    if res.error:
        raise ValueError(res.error)
    rows: list[list[Any]] = res.rows
    if not rows:
        raise ValueError(_none_of(query, customer, kind))
    if len(rows) > MAX_CANDIDATES:
        step = len(rows) / MAX_CANDIDATES
        rows = [rows[int(i * step)] for i in range(MAX_CANDIDATES)]
    feats = []
    names = []
    for j, name in ((3, "duration_s"), (4, "distance"), (5, "load")):
        col = np.array([np.nan if r[j] is None else float(r[j]) for r in rows])
        if np.isnan(col).all():
            continue
        col = np.where(np.isnan(col), np.nanmedian(col), col)
        q1, q3 = np.percentile(col, [25, 75])
        feats.append((col - np.median(col)) / (q3 - q1 if q3 > q1 else 1.0))
        names.append(name)
    x = np.stack(feats, axis=1)
    dist = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=2)).sum(axis=1)
    best = rows[int(np.argmin(dist))]
    return {"customer_id": customer, "kind": kind, "machine_id": best[0], "seq": best[1],
            "started_at": best[2], "duration_s": best[3], "distance": best[4],
            "load": best[5], "events": best[6], "candidates": len(rows), "features": names}
