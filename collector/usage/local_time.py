"""Local wall times to instants by the zone rules the views count days with.

The views put instants on local days with DuckDB's ICU (collector/usage/views.py). A
local time read from a file (a weighbridge ticket without a UTC offset) must become an
instant by the same rules: Python's zoneinfo reads the system's tz database, which can
be older than ICU's (a zone whose rules changed lately would then be an hour apart from
the views). ``IcuZone.instant`` finds every instant whose wall time in the zone is the
one given: none is a time the clocks skipped, two one they repeated.
"""

from __future__ import annotations

import datetime as dt

from shared import duck

__all__ = ["IcuZone"]

#: s either side of a wall time where the zone's offsets are looked up: any clock change
#: that could make it skipped or repeated lies within a day of it
_AROUND = 86400.0


class IcuZone:
    """One IANA zone's rules as DuckDB's ICU has them, on a connection of its own."""

    def __init__(self, key: str) -> None:
        self.key = key
        self._con = duck.connect()
        self._con.execute("SET TimeZone = 'UTC'")

    def close(self) -> None:
        self._con.close()

    def walls(self, instants: list[float]) -> list[float]:
        """Each instant's wall time in the zone, as seconds of a UTC clock."""
        rows = self._con.execute(
            "SELECT epoch(timezone(?, to_timestamp(x))) FROM unnest(?::DOUBLE[]) "
            "WITH ORDINALITY u(x, i) ORDER BY i", [self.key, instants]).fetchall()
        return [float(r[0]) for r in rows]

    def instants(self, wall: dt.datetime) -> list[float]:
        """The instants (Unix s) whose wall time here is ``wall`` (naive), ascending."""
        w = wall.replace(tzinfo=dt.UTC).timestamp()
        probes = [w - _AROUND, w, w + _AROUND]
        offsets = {round(x - p, 6) for x, p in zip(self.walls(probes), probes, strict=True)}
        cands = sorted(w - off for off in offsets)
        return [c for c, back in zip(cands, self.walls(cands), strict=True)
                if abs(back - w) < 1e-6]
