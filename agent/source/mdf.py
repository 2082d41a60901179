"""ASAM MDF4 measurement files, as engineers record them, read through a channel mapping.

``identify LOG.mf4 --mdf-map deploy/mdf-mapping.toml``: each log column names the MDF
channel it comes from (with scale and offset); channels recorded at different rates
are brought onto the time base of the ``t`` reference channel's group by last value
(zero-order hold), so the result is an ordinary sensor log. Install with ``[mdf]``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from agent.source import MDF_SUFFIXES
from shared.errors import LogFormatError, UsageError
from shared.extras import existing_log, need
from shared.signals import COLUMNS, Samples
from shared.tomlfile import parse_toml

__all__ = ["read_mdf", "MDF_SUFFIXES"]


def read_mdf(path: str | Path, mapping: str | Path) -> Samples:
    MDF = need("asammdf", "mdf", "MDF4 files").MDF
    path = existing_log(path)
    try:
        text = Path(mapping).read_text("utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise UsageError(f"{mapping}: cannot read the MDF channel mapping: {e}") from None
    spec = parse_toml(text, f"{mapping}: the MDF channel mapping", UsageError).get("channels")
    if not isinstance(spec, dict):
        raise UsageError(f"{mapping}: the MDF channel mapping has no [channels] table")
    cols = [c for c in COLUMNS if c != "t"]
    missing = [c for c in cols if c not in spec]
    if missing:
        raise UsageError(f"{mapping}: [channels] lacks {', '.join(missing)}")
    for c in cols + [c for c in ("oil_temp",) if c in spec]:
        _check_entry(mapping, c, spec[c])
    try:
        mdf = MDF(str(path))
    except Exception as e:   # asammdf raises many kinds on a bad file
        raise LogFormatError(f"{path}: not a readable MDF file: {e}") from None
    optional = [c for c in ("oil_temp",) if c in spec]
    try:
        t = np.asarray(_channel(mdf, path, spec, cols[0]).timestamps, dtype=np.float64)
        out: dict[str, np.ndarray | None] = {}
        for c in cols + optional:
            try:
                sig = _channel(mdf, path, spec, c)
            except LogFormatError:
                if c in optional:      # mapped, but not recorded in this file: not known
                    out[c] = None
                    continue
                raise
            out[c] = _held(sig, spec[c], t)
    finally:
        mdf.close()
    s = Samples.from_columns({"t": t, **out})
    from agent.source.logfile import validate
    validate(s, str(path))       # a sensor log's rules: time, directions, oil temperature
    return s


def _check_entry(mapping: str | Path, col: str, ch: object) -> None:
    """One [channels] entry: a table with the channel's name, finite scale and offset."""
    if not isinstance(ch, dict) or not isinstance(ch.get("channel"), str):
        raise UsageError(f"{mapping}: [channels] {col} must be a table with a channel name, "
                         f"{{ channel = \"...\" }}, got {ch!r:.60}")
    for k in ("scale", "offset"):
        v = ch.get(k, 0.0)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise UsageError(f"{mapping}: [channels] {col}.{k} must be a finite number, "
                             f"got {v!r:.40}")


def _channel(mdf, path: Path, spec: dict, col: str):
    """The signal of column ``col``'s channel (asammdf raises several kinds on a name it
    does not have)."""
    name = spec[col]["channel"]
    try:
        return mdf.get(name)
    except Exception:
        raise LogFormatError(f"{path}: no channel {name!r} (for {col})") from None


def _held(sig, ch: dict, t: np.ndarray) -> np.ndarray:
    """A channel's values (scaled) held onto the time base ``t``; NaN before its first."""
    ts = np.asarray(sig.timestamps, dtype=np.float64)
    v = np.asarray(sig.samples, dtype=np.float64) * float(ch.get("scale", 1.0)) \
        + float(ch.get("offset", 0.0))
    i = np.searchsorted(ts, t, "right") - 1
    return np.where(i >= 0, v[np.clip(i, 0, len(v) - 1)], np.nan)
