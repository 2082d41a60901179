"""ASAM MDF4 measurement files, as engineers record them, read through a channel mapping.

``identify LOG.mf4 --mdf-map deploy/mdf-mapping.toml``: each log column names the MDF
channel it comes from (with scale and offset); channels recorded at different rates
are brought onto the time base of the ``t`` reference channel's group by last value
(zero-order hold), so the result is an ordinary sensor log. Install with ``[mdf]``.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from agent.source import MDF_SUFFIXES
from shared.errors import LogFormatError, UsageError
from shared.extras import existing_log, need
from shared.signals import COLUMNS, Samples

__all__ = ["read_mdf", "MDF_SUFFIXES"]


def read_mdf(path: str | Path, mapping: str | Path) -> Samples:
    MDF = need("asammdf", "mdf", "MDF4 files").MDF
    path = existing_log(path)
    try:
        spec = tomllib.loads(Path(mapping).read_text("utf-8"))["channels"]
    except (OSError, KeyError, tomllib.TOMLDecodeError) as e:
        raise UsageError(f"{mapping}: cannot read the MDF channel mapping: {e}") from None
    cols = [c for c in COLUMNS if c != "t"]
    missing = [c for c in cols if c not in spec]
    if missing:
        raise UsageError(f"{mapping}: [channels] lacks {', '.join(missing)}")
    try:
        mdf = MDF(str(path))
    except Exception as e:   # asammdf raises many kinds on a bad file
        raise LogFormatError(f"{path}: not a readable MDF file: {e}") from None
    optional = [c for c in ("oil_temp",) if c in spec]
    try:
        ref = mdf.get(spec[cols[0]]["channel"])
        t = np.asarray(ref.timestamps, dtype=np.float64)
        out: dict[str, np.ndarray | None] = {}
        for c in cols + optional:
            ch = spec[c]
            try:
                sig = mdf.get(ch["channel"])
            except Exception:
                if c in optional:      # mapped, but not recorded in this file: not known
                    out[c] = None
                    continue
                raise LogFormatError(f"{path}: no channel {ch['channel']!r} (for {c})") from None
            out[c] = _held(sig, ch, t)
    finally:
        mdf.close()
    s = Samples.from_columns({"t": t, **out})
    if s.oil_temp is not None:
        from agent.source.logfile import check_oil_temp
        check_oil_temp(s.oil_temp, str(path))
    return s


def _held(sig, ch: dict, t: np.ndarray) -> np.ndarray:
    """A channel's values (scaled) held onto the time base ``t``; NaN before its first."""
    ts = np.asarray(sig.timestamps, dtype=np.float64)
    v = np.asarray(sig.samples, dtype=np.float64) * float(ch.get("scale", 1.0)) \
        + float(ch.get("offset", 0.0))
    i = np.searchsorted(ts, t, "right") - 1
    return np.where(i >= 0, v[np.clip(i, 0, len(v) - 1)], np.nan)
