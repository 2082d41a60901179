"""ISO 15143-3 (AEMP 2.0) fleet snapshot: the counters mixed-fleet tools read.

``fleet-collector aemp --db FILE --out DIR`` writes DIR/Fleet/1.json, 2.json, ... with
100 equipment items per page and self/next links. Counters are cumulative sums over
every cycle the database holds, so a late cycle can only raise them.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from shared import wire

__all__ = ["snapshot", "write_snapshot", "PAGE"]

PAGE = 100
OEM = "Wheel-loader usage (simulated fleet)"

_SQL = """
SELECT p.machine_id, p.customer_id, coalesce(m.model, p.model) AS model,
       p.operating_h, p.dormant_h, p.fuel_l, p.loads, p.tonnes,
       strftime(timezone('UTC', t.last_end), '%Y-%m-%dT%H:%M:%SZ') AS at
FROM machine_profile p
JOIN (SELECT machine_id, max(ended_at) AS last_end FROM cycles GROUP BY 1) t USING (machine_id)
LEFT JOIN machines m USING (machine_id)
ORDER BY p.machine_id
"""


def snapshot(query: Callable[[str], wire.SqlResult], base_url: str = "Fleet"
             ) -> list[dict]:
    res = query(_SQL)
    if res.error:
        raise ValueError(res.error)
    rows = [dict(zip(res.columns, r, strict=True)) for r in res.rows]
    pages = []
    n_pages = max(1, -(-len(rows) // PAGE))
    for k in range(n_pages):
        items = []
        for r in rows[k * PAGE:(k + 1) * PAGE]:
            at = r["at"]
            items.append({
                "EquipmentHeader": {"OEMName": OEM, "Model": r["model"],
                                    "EquipmentID": r["machine_id"],
                                    "SerialNumber": r["machine_id"],
                                    "CustomerID": r["customer_id"]},
                "CumulativeOperatingHours": {"datetime": at,
                                             "Hour": round(r["operating_h"] or 0.0, 2)},
                "CumulativeIdleHours": {"datetime": at,
                                        "Hour": round(r["dormant_h"] or 0.0, 2)},
                "FuelUsed": {"datetime": at, "FuelUnits": "litre",
                             "FuelConsumed": round(r["fuel_l"] or 0.0, 2)},
                "CumulativeLoadCount": {"datetime": at, "Count": int(r["loads"] or 0)},
                "CumulativePayloadTotals": {"datetime": at, "PayloadUnits": "tonne",
                                            "Payload": round(r["tonnes"] or 0.0, 2)},
            })
        links = [{"rel": "self", "href": f"{base_url}/{k + 1}"}]
        if k + 1 < n_pages:
            links.append({"rel": "next", "href": f"{base_url}/{k + 2}"})
        pages.append({"Fleet": {"version": "2", "snapshotTime": max(
            (i["CumulativeOperatingHours"]["datetime"] for i in items), default=None),
            "Links": links, "Equipment": items}})
    return pages


def write_snapshot(query, out: str | Path) -> list[Path]:
    d = Path(out) / "Fleet"
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, page in enumerate(snapshot(query), 1):
        p = d / f"{k}.json"
        p.write_text(json.dumps(page, indent=1), encoding="utf-8")
        paths.append(p)
    return paths
