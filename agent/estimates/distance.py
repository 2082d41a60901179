"""Loaded distance r, equation (7), and the short/long split of section 4.3.1."""

from __future__ import annotations

from collections.abc import Sequence

from agent.events.detector import Event

__all__ = ["loaded_distance", "split_kind", "unload_window"]


def loaded_distance(events: Sequence[Event], word: str) -> float | None:
    """r = integral of v from the first l to the u (m); None if the word lacks them.

    Events carry the cumulative signed distance, so r is a difference.
    """
    il = word.find("l")
    iu = word.rfind("u")
    if il < 0 or iu < il:
        return None
    return events[iu].dist - events[il].dist


def split_kind(kind: str, r: float | None, psi: float) -> str:
    """short_<kind> if r <= psi, long_<kind> if r > psi (psi = 30 m by default)."""
    if r is None:
        return f"short_{kind}"
    return f"long_{kind}" if r > psi else f"short_{kind}"


def unload_window(events: Sequence[Event], word: str) -> tuple[float, float] | None:
    """(t_b, t_u) for load estimation: t_u the unloading; t_b the backward event that
    precedes the last forward event before unloading (the reversal out of the pile,
    or of the last repositioning toggle), so [t_b, t_u] spans the lift to the dump."""
    iu = word.rfind("u")
    if iu < 0:
        return None
    jf = word.rfind("f", 0, iu)
    jb = word.rfind("b", 0, jf) if jf >= 0 else -1
    if jb < 0:
        jb = word.rfind("l", 0, iu)
        if jb < 0:
            return None
    return events[jb].t, events[iu].t
