"""The identifier's front end: samples -> (kept signals and idle mask, events).

``make_frontend`` returns the compiled core where it was built, else the numpy
reference (``Preprocessor`` + ``EventDetector``); both give the same events.
"""

from __future__ import annotations

from agent.events import fast
from agent.events.detector import Event, EventDetector
from agent.events.preprocess import Kept, Preprocessor
from shared.profile import IdentifierParams
from shared.signals import Samples

__all__ = ["ReferenceFrontEnd", "make_frontend"]


class ReferenceFrontEnd:
    """The numpy implementation, vectorised per chunk."""

    def __init__(self, params: IdentifierParams, metres_per_shaft_rad: float) -> None:
        self._pre = Preprocessor(metres_per_shaft_rad, params.neutral_coasting)
        self._det = EventDetector(params)

    def reset(self) -> None:
        self._pre.reset()
        self._det.reset()

    def update(self, s: Samples) -> tuple[Kept, list[Event]]:
        c = self._pre.update(s)
        events = self._det.update(c)
        fuel = float(c.fuel[-1]) if len(c) else float("nan")
        return Kept(c.t, c.lift, c.pls, self._det.last_steady, fuel), events

    def flush(self) -> list[Event]:
        return self._det.flush()


def make_frontend(params: IdentifierParams, metres_per_shaft_rad: float,
                  compiled: bool | None = None):
    """``compiled`` None: the compiled core if available; True/False to force."""
    if compiled is None:
        compiled = fast.available()
    if compiled:
        return fast.FastFrontEnd(params, metres_per_shaft_rad)
    return ReferenceFrontEnd(params, metres_per_shaft_rad)
