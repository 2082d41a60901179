"""Online cycle matching (section 4.2) over the event stream.

After every event the matcher holds the set of automaton states consistent
with the events since the last accepted cycle, one *thread* per
(pattern, state) with where it started and how many edits it used, so a
cycle is emitted as soon as it is decided:

- A thread reaching an accepting state makes a *candidate*. Where candidates
  overlap, the preferred one wins: higher priority (as in the paper), then fewer
  edits, then the later start: a cycle does not swallow unexplained events
  before it (travel legs parsed as repositioning toggles), they stay unspecified.
- A candidate is emitted once its end is known (the next event, SPEC section 3)
  and no live thread that overlaps it could still produce a preferred one.
- Beyond the paper: optional events (weak l, reversal candidates) may be used
  or skipped at no cost; ``max_edits`` tolerates extra or missing events inside
  a cycle; a stop d ... a shorter than ``pause_max`` is absorbed by a cycle in
  progress; ``max_duration`` bounds every thread, so memory stays bounded.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from agent.cycles.patterns import Pattern
from agent.events.detector import Event

__all__ = ["Match", "Matcher", "ThreadState"]


@dataclass(slots=True)
class _Thread:
    pat: int
    pos: int
    start: int            # absolute index of the first event
    cost: int
    word: str
    taken: tuple[int, ...]  # absolute indices of the events in the word
    paused: float | None = None  # time of the absorbed d, while waiting for its a


@dataclass(slots=True)
class Match:
    """An identified cycle before estimation. ``events`` are the events of the word."""

    pattern: Pattern
    word: str
    events: list[Event]
    cost: int
    start_idx: int
    last_idx: int
    end: Event | None = None   # the event following the last one (None: end of stream)
    extra: dict[str, Any] = field(default_factory=dict)

    def key(self) -> tuple:
        """Preference among overlapping candidates, smallest first."""
        return (-self.pattern.priority, self.cost, -self.start_idx, -self.last_idx)


@dataclass(frozen=True, slots=True)
class ThreadState:
    """One consistent automaton state, for live status."""

    kind: str
    state: int
    progress: float       # events matched / (matched + fewest still needed)
    started: float        # time of the thread's first event


class Matcher:
    """``push(event) -> list[Match]``; ``flush(end_t) -> list[Match]``."""

    def __init__(self, patterns: list[Pattern],
                 assess: Callable[[Match], bool] | None = None) -> None:
        """``assess(match)`` is called on every candidate: it may attach estimates to
        ``match.extra`` and veto the candidate by returning False."""
        self.patterns = sorted(patterns, key=lambda p: -p.priority)
        self.assess = assess
        # transition tables: state -> letter -> next states; and the states reached by
        # skipping one expected edit letter (a missing event) before reading the letter
        self._step_tab, self._skip_tab = [], []
        for p in self.patterns:
            A = p.automaton
            step = [{} for _ in A.sym]
            skip = [{} for _ in A.sym]
            for q0 in range(len(A.sym)):
                for q in A.follow[q0]:
                    step[q0].setdefault(A.sym[q], []).append(q)
                    if A.sym[q] in p.edit_letters:
                        for r in A.follow[q]:
                            skip[q0].setdefault(A.sym[r], []).append(r)
            self._step_tab.append([{k: tuple(v) for k, v in d.items()} for d in step])
            self._skip_tab.append([{k: tuple(v) for k, v in d.items()} for d in skip])
        self.reset()

    def reset(self) -> None:
        self._events: dict[int, Event] = {}
        self._n = 0
        self._threads: list[_Thread] = []
        self._cands: list[Match] = []

    # -- public ------------------------------------------------------------------------
    def push(self, e: Event) -> list[Match]:
        i = self._n
        self._n += 1
        self._events[i] = e
        if not e.optional:
            for c in self._cands:
                if c.end is None:
                    c.end = e
        self._step(i, e)
        out = self._decide()
        self._prune()
        return out

    def flush(self) -> list[Match]:
        """End of stream: emit what is pending (ends stay None = end of data)."""
        self._threads.clear()
        out = self._decide(final=True)
        self.reset()
        return out

    def states(self) -> list[ThreadState]:
        out = []
        for th in self._threads:
            p = self.patterns[th.pat]
            need = p.automaton.to_accept[th.pos]
            got = len(th.word)
            out.append(ThreadState(p.kind, th.pos, got / (got + need) if got + need else 1.0,
                                   self._events[th.start].t))
        return out

    # -- internals -----------------------------------------------------------------------
    def _step(self, i: int, e: Event) -> None:
        nxt: dict[tuple[int, int, bool], _Thread] = {}
        get = nxt.get

        def add(th: _Thread) -> None:
            k = (th.pat, th.pos, th.paused is not None)
            old = get(k)
            if old is None or th.cost < old.cost or (th.cost == old.cost
                                                     and th.start > old.start):
                nxt[k] = th

        letters, t, optional, ev = e.letters, e.t, e.optional, self._events
        for th in self._threads:
            p = self.patterns[th.pat]
            if t - ev[th.start].t > p.max_duration:
                continue
            if th.paused is not None:
                if optional:
                    add(th)
                elif letters == "a" and t - th.paused <= p.pause_max:
                    add(_Thread(th.pat, th.pos, th.start, th.cost, th.word + "a",
                                th.taken + (i,)))
                continue
            step, skip = self._step_tab[th.pat][th.pos], self._skip_tab[th.pat][th.pos]
            edit = th.cost < p.max_edits
            for x in letters:
                for q in step.get(x, ()):
                    add(_Thread(th.pat, q, th.start, th.cost, th.word + x, th.taken + (i,)))
                if edit:  # one expected event missing before this one
                    for r in skip.get(x, ()):
                        add(_Thread(th.pat, r, th.start, th.cost + 1, th.word + x,
                                    th.taken + (i,)))
            if optional:
                add(th)
            else:
                if edit and letters in p.edit_letters:  # an extra event
                    add(_Thread(th.pat, th.pos, th.start, th.cost + 1, th.word + letters,
                                th.taken + (i,)))
                if letters == "d" and p.pause_max > 0:
                    add(_Thread(th.pat, th.pos, th.start, th.cost, th.word + "d",
                                th.taken + (i,), paused=t))
        if not optional:  # cycles start at a real event
            for pi in range(len(self.patterns)):
                for q in self._step_tab[pi][0].get(letters, ()):
                    add(_Thread(pi, q, i, 0, letters, (i,)))
        self._threads = []
        for th in nxt.values():
            A = self.patterns[th.pat].automaton
            if th.paused is None and th.pos in A.last:
                self._offer(Match(self.patterns[th.pat], th.word,
                                  [ev[j] for j in th.taken], th.cost, th.start, i))
                if not A.follow[th.pos]:
                    continue
            self._threads.append(th)

    def _offer(self, m: Match) -> None:
        if self.assess is not None and not self.assess(m):
            return
        over = [c for c in self._cands if c.start_idx <= m.last_idx and m.start_idx <= c.last_idx]
        if all(m.key() < c.key() for c in over):
            self._cands = sorted([c for c in self._cands if c not in over] + [m],
                                 key=lambda c: c.start_idx)

    def _decide(self, final: bool = False) -> list[Match]:
        out: list[Match] = []
        while self._cands:
            m = self._cands[0]
            if not final and (m.end is None or self._blocked(m)):
                break
            out.append(self._cands.pop(0))
            self._threads = [th for th in self._threads if th.start > m.last_idx]
            self._cands = [c for c in self._cands if c.start_idx > m.last_idx]
        return out

    def _blocked(self, m: Match) -> bool:
        mk = m.key()
        for th in self._threads:
            if th.start <= m.last_idx:
                p = self.patterns[th.pat]
                if (-p.priority, th.cost, -th.start) <= mk[:3]:
                    return True
        return False

    def _prune(self) -> None:
        keep = min([th.start for th in self._threads] + [c.start_idx for c in self._cands]
                   + [self._n - 1])
        for j in [j for j in self._events if j < keep]:
            del self._events[j]
