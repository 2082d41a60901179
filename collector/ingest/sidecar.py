"""How a running collector is found: its name and the sidecar file beside its database.

The sidecar (``<db>.collector.json``) says where the collector's SQL and admin faces
are, for the office commands on the same host (collector/query/remote.py).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["collector_name", "sidecar_path"]


def collector_name(db: str | Path) -> str:
    """This collector's own key chunk: its database file name and process id, so that
    collectors in a mesh answer only for their own database."""
    stem = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in Path(db).stem)
    return f"{stem}-{os.getpid()}"


def sidecar_path(db: str | Path) -> Path:
    """Where a running collector says how to reach it (for ``fleet-collector sql``)."""
    return Path(str(db) + ".collector.json")
