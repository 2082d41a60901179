"""The online identifier: samples -> events -> cycles -> estimates, in bounded memory.

    front end (clean, rules 1-6) -> Matcher -> estimates -> Cycle
    (the cleaned signals go to the load estimator's history; operator changes to an
    OperatorTrack; the oil temperature, where the log has it, to an OilTemperature,
    which the load model's temperature term corrects each cycle's load with)

``Identifier.update(chunk) -> list[Cycle]`` for chunks of any size (the same
cycles whatever the chunking; a long chunk is fed through in blocks of BLOCK
samples), ``flush()`` at the end of a stream.
"""

from __future__ import annotations

from typing import Any

import msgspec

from agent.cycles.matcher import Match, Matcher, ThreadState
from agent.cycles.patterns import Pattern, default_patterns
from agent.estimates.distance import backout, loaded_distance, split_kind, unload_window
from agent.estimates.load import LoadEstimate, LoadEstimator
from agent.estimates.temperature import OilTemperature
from agent.estimates.uncertainty import load_sd
from agent.events.detector import Event
from agent.events.frontend import make_frontend
from agent.health import RESTS_ON, Finding, Health
from agent.operators import OperatorTrack
from shared.profile import MachineProfile
from shared.signals import Samples

__all__ = ["Cycle", "Identifier", "LiveState", "identify"]

#: A long chunk (a whole log) is identified in blocks of this many samples: the same
#: cycles (any chunking gives the same result), with working memory bounded by the block
#: instead of the log, and cycles decided while the log is still being read.
BLOCK = 65536

#: An approximate (edited) match of a load-carrying pattern must carry at least this
#: share of max_load: an edit may repair a loading cycle, never invent one.
APPROX_MIN_LOAD_SHARE = 0.25

#: m: ... and must show the machine backing out of the pile at least this far between
#: its fill and its dump (agent.estimates.distance.backout): an edit may stand in for an
#: event the signals missed, not for the drive from the pile to the receiver.
APPROX_MIN_BACKOUT = 2.0


class Cycle(msgspec.Struct, kw_only=True, omit_defaults=False):
    """One identified cycle (the fields of identify's JSON lines, docs/commands.md, first)."""

    kind: str
    start: float
    end: float
    events: str
    distance: float | None
    load: float | None
    fuel: float
    duration: float
    edits: int = 0
    pressure: float | None = None   # estimated lift-cylinder pressure, bar
    operator: str | None = None
    #: t, one standard deviation of ``load`` (agent/estimates/uncertainty.py)
    load_sd: float | None = None
    #: degC, the hydraulic oil at the cycle's load window (agent/estimates/temperature.py);
    #: None without a load window or without the log's oil_temp column
    oil_temp: float | None = None
    #: the log columns under a health finding (agent/health.py) while the cycle ran;
    #: an estimate resting on one of them (health.RESTS_ON) is None
    suspect: list[str] = []


class LiveState(msgspec.Struct, kw_only=True):
    """The identifier's live state: what may be in progress right now (``run`` publishes
    it, in absolute time, as a wire.Status for on-board control)."""

    t: float
    last_event: str | None
    last_event_t: float | None
    in_cycle_since: float | None
    states: list[dict[str, Any]]


class Identifier:
    def __init__(self, profile: MachineProfile, patterns: list[Pattern] | None = None,
                 compiled: bool | None = None) -> None:
        """``compiled``: the compiled cores of every stage, the event detector, the matcher
        and the load estimator (None: where built; False: the Python/numpy references)."""
        self.profile = profile
        self.params = profile.identifier
        self.patterns = patterns if patterns is not None else default_patterns()
        self.compiled = compiled
        self._front = make_frontend(self.params, profile.metres_per_shaft_rad, compiled)
        self._load = LoadEstimator(self.params, profile.load_model, compiled)
        self._match = Matcher(self.patterns, assess=self._assess, compiled=compiled)
        self._t_last = float("nan")
        self._fuel_last = 0.0
        self._last_event: Event | None = None
        self._operators = OperatorTrack()
        self._oil = OilTemperature(self.params.history)
        self.health = Health(profile)
        self.n_samples = 0

    def reset(self) -> None:
        self.__init__(self.profile, self.patterns, self.compiled)  # type: ignore[misc]

    # -- streaming -----------------------------------------------------------------------
    def update(self, chunk: Samples) -> list[Cycle]:
        if len(chunk) <= BLOCK:
            return self._update(chunk)
        out: list[Cycle] = []
        for part in chunk.chunks(BLOCK):
            out += self._update(part)
        return out

    @property
    def findings(self) -> list[Finding]:
        """The health findings so far, in the order raised (agent/health.py)."""
        self.health.drain()
        return self.health.findings

    def _update(self, chunk: Samples) -> list[Cycle]:
        self.health.update(chunk)
        k, events = self._front.update(chunk)
        if len(k):
            self._load.update(k.t, k.lift, k.pls, k.steady)
            self._t_last = float(k.t[-1])
            self._fuel_last = k.fuel_end
            self.n_samples += len(k)
        if chunk.operator is not None:
            self._operators.update(chunk.t, chunk.operator)
        if chunk.oil_temp is not None:
            self._oil.update(chunk.t, chunk.oil_temp)
        return self._push(events)

    def flush(self) -> list[Cycle]:
        self.health.flush()
        out = self._push(self._front.flush())
        out += [self._finish(m) for m in self._match.flush()]
        return out

    def last_event(self) -> Event | None:
        return self._last_event

    def live_state(self) -> LiveState:
        states = self._match.states()
        return LiveState(
            t=self._t_last,
            last_event=self._last_event.letters if self._last_event else None,
            last_event_t=self._last_event.t if self._last_event else None,
            in_cycle_since=min((s.started for s in states), default=None),
            states=[_state(s) for s in states],
        )

    # -- internals -------------------------------------------------------------------------
    def _push(self, events: list[Event]) -> list[Cycle]:
        out: list[Cycle] = []
        for e in events:
            self._last_event = e
            out += [self._finish(m) for m in self._match.push(e)]
        return out

    def _assess(self, m: Match) -> bool:
        """Estimate the load while the signals are still on board; veto unconfirmed edits."""
        if m.pattern.estimate_load:
            w = unload_window(m.events, m.word)
            est = self._load.estimate_stats(*w) if w else None
            oil = self._oil.at(*w) if w else None
            load, p = (self._oil_load(est, oil), est.pressure) if est else (None, None)
            m.extra["load"], m.extra["pressure"], m.extra["estimate"] = load, p, est
            m.extra["oil_temp"] = oil
            if m.cost > 0 and (load is None
                               or load < APPROX_MIN_LOAD_SHARE * self.profile.max_load
                               or backout(m.events, m.word) < APPROX_MIN_BACKOUT):
                return False
        return True

    def _oil_load(self, est: LoadEstimate, oil: float | None) -> float | None:
        """The estimate's load, with the load model's temperature term where the profile
        has one and the cycle's oil temperature is known (else as estimated)."""
        model = self.profile.load_model
        if est.pressure is None or oil is None or model.temp_coeff is None:
            return est.load
        return max(model.load(est.pressure, oil), 0.0)

    def _finish(self, m: Match) -> Cycle:
        first = m.events[0]
        if m.end is not None:
            end_t, end_fuel = m.end.t, m.end.fuel
        else:
            end_t, end_fuel = self._t_last, self._fuel_last
        kind = m.pattern.kind
        r = None
        if m.pattern.split_by_distance:
            r = loaded_distance(m.events, m.word, self.params.r_from_pile)
            kind = split_kind(kind, r, self.params.long_distance)
        est, sd = m.extra.get("estimate"), None
        if est is not None and est.load is not None:
            sd = load_sd(self.profile.load_model, self.profile.max_load, est.spread,
                         est.samples, est.rate, m.cost, self.params.load_method != "paper")
        suspect = self.health.suspect(first.t, end_t)
        load = m.extra.get("load")
        pressure = m.extra.get("pressure")
        if any(s in suspect for s in RESTS_ON["load"]):
            load, sd, pressure = None, None, None
        if r is not None and any(s in suspect for s in RESTS_ON["distance"]):
            r = None
        return Cycle(
            kind=kind, start=first.t, end=end_t, events=m.word,
            distance=None if r is None else round(r, 3),
            load=_round(load, 3),
            fuel=round(end_fuel - first.fuel, 5),
            duration=round(end_t - first.t, 3), edits=m.cost,
            pressure=_round(pressure, 1),
            operator=self._operators.at(first.t), load_sd=_round(sd, 3),
            oil_temp=_round(m.extra.get("oil_temp"), 1), suspect=suspect,
        )


def _round(x: float | None, nd: int) -> float | None:
    return None if x is None else round(float(x), nd)


def _state(s: ThreadState) -> dict[str, Any]:
    return {"kind": s.kind, "state": s.state, "progress": round(s.progress, 3),
            "since": s.started}


def identify(samples: Samples, profile: MachineProfile, patterns: list[Pattern] | None = None,
             chunk: int | None = None, compiled: bool | None = None) -> list[Cycle]:
    """Whole-log convenience: feed ``samples`` (in chunks of ``chunk`` rows, or at once)."""
    ident = Identifier(profile, patterns, compiled)
    out: list[Cycle] = []
    if chunk is None:
        out += ident.update(samples)
    else:
        for part in samples.chunks(chunk):
            out += ident.update(part)
    out += ident.flush()
    return out
