"""Cycle patterns: regular expressions over events, compiled to position automata.

A pattern's regular expression is compiled by Glushkov's construction: one
automaton state per letter occurrence (plus the initial state 0), no epsilon
moves, so "the set of states consistent with the events" (section 4.2) is a
plain set of positions.
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from shared.errors import PatternError
from shared.tomlfile import read_toml

__all__ = ["Pattern", "load_patterns", "default_patterns", "compile_regex", "ALPHABET"]

ALPHABET = frozenset("abdflu")


@dataclass(frozen=True)
class Automaton:
    """Position automaton: ``sym[q]`` is the letter read on entering state q (q >= 1)."""

    sym: tuple[str, ...]                 # index 0 unused
    first: frozenset[int]
    last: frozenset[int]
    follow: tuple[frozenset[int], ...]   # follow[q]; follow[0] == first
    to_accept: tuple[int, ...]           # fewest letters from q to an accepting state


@dataclass(frozen=True)
class Pattern:
    kind: str
    regex: str
    priority: int
    max_edits: int = 0
    edit_letters: str = "fbl"
    pause_max: float = 0.0
    max_duration: float = 1e9
    min_lead: float = 0.0
    split_by_distance: bool = False
    estimate_load: bool = False
    automaton: Automaton = field(repr=False, default=None)  # type: ignore[assignment]


# -- regex parser -> (nullable, first, last) with follow sets, Glushkov style ------------------

class _Parser:
    def __init__(self, text: str, where: str) -> None:
        self.s = "".join(text.split())
        self.i = 0
        self.where = where
        self.sym: list[str] = [""]
        self.follow: dict[int, set[int]] = {}

    def error(self, msg: str) -> PatternError:
        return PatternError(f"{self.where}: {msg} at character {self.i + 1} of {self.s!r}")

    def peek(self) -> str:
        return self.s[self.i] if self.i < len(self.s) else ""

    def parse(self):
        if not self.s:
            raise self.error("empty regular expression")
        node = self.alt()
        if self.i != len(self.s):
            raise self.error(f"unexpected {self.peek()!r}")
        return node

    def alt(self):
        n, f, l = self.cat()
        while self.peek() == "|":
            self.i += 1
            n2, f2, l2 = self.cat()
            n, f, l = n or n2, f | f2, l | l2
        return n, f, l

    def cat(self):
        if self.peek() in ("", "|", ")"):
            raise self.error("empty alternative")
        n, f, l = True, set(), set()
        while self.peek() not in ("", "|", ")"):
            n2, f2, l2 = self.rep()
            for q in l:
                self.follow[q] |= f2
            f = f | f2 if n else f
            l = l2 | l if n2 else l2
            n = n and n2
        return n, f, l

    def rep(self):
        n, f, l = self.atom()
        while self.peek() in ("*", "+", "?"):
            op = self.peek()
            self.i += 1
            if op in "*+":
                for q in l:
                    self.follow[q] |= f
            if op in "*?":
                n = True
        return n, f, l

    def atom(self):
        c = self.peek()
        if c == "(":
            self.i += 1
            r = self.alt()
            if self.peek() != ")":
                raise self.error("missing ')'")
            self.i += 1
            return r
        if c in ALPHABET:
            self.i += 1
            q = len(self.sym)
            self.sym.append(c)
            self.follow[q] = set()
            return False, {q}, {q}
        if c in ("*", "+", "?"):
            raise self.error(f"nothing to repeat before {c!r}")
        raise self.error(f"{c!r} is not an event letter (expected one of a b d f l u)")


#: caps on one pattern, so that a pattern file's compile time and the matcher's tables
#: stay bounded (the shipped patterns: at most 57 characters, 2 levels, 17 letters):
#: characters of its regular expression, nesting of its parentheses, letters (automaton
#: states, one per letter occurrence; the tables grow with their square)
REGEX_MAX, DEPTH_MAX, STATES_MAX = 1000, 32, 256
#: patterns in a file, their states together; the range of a priority
PATTERNS_MAX, FILE_STATES_MAX, PRIORITY_MAX = 64, 1024, 1_000_000


def _check_size(regex: str, where: str) -> None:
    """The caps, checked by one pass over the text before it is parsed (the parser
    recurses per parenthesis)."""
    if len(regex) > REGEX_MAX:
        raise PatternError(f"{where}: regex of {len(regex)} characters (at most {REGEX_MAX})")
    depth = most = letters = 0
    for c in regex:
        depth += (c == "(") - (c == ")")
        most = max(most, depth)
        letters += c in ALPHABET
    if most > DEPTH_MAX:
        raise PatternError(f"{where}: parentheses nested {most} deep (at most {DEPTH_MAX})")
    if letters > STATES_MAX:
        raise PatternError(f"{where}: {letters} event letters, one automaton state each (at "
                           f"most {STATES_MAX})")


def compile_regex(regex: str, where: str = "pattern") -> Automaton:
    _check_size(regex, where)
    ps = _Parser(regex, where)
    nullable, first, last = ps.parse()
    if nullable:
        raise PatternError(f"{where}: {regex!r} matches the empty word; a cycle needs events")
    n = len(ps.sym)
    follow = [frozenset(first)] + [frozenset(ps.follow[q]) for q in range(1, n)]
    return Automaton(tuple(ps.sym), frozenset(first), frozenset(last), tuple(follow),
                     _to_accept(follow, last))


def _to_accept(follow: list[frozenset[int]], last: set[int]) -> tuple[int, ...]:
    """Fewest letters from each state to an accepting one: breadth first from the
    accepting states over the reversed follow edges, each edge once."""
    n = len(follow)
    back: list[list[int]] = [[] for _ in range(n)]
    for q in range(n):
        for r in follow[q]:
            back[r].append(q)
    dist = [10**9] * n
    todo = deque(sorted(last))
    for q in todo:
        dist[q] = 0
    while todo:
        r = todo.popleft()
        for q in back[r]:
            if dist[q] > dist[r] + 1:
                dist[q] = dist[r] + 1
                todo.append(q)
    return tuple(dist)


#: a kind, with short_/long_ in front, fits the collector's rule (shared/wire.py)
_KIND = re.compile(r"[a-z][a-z0-9_]{0,57}")
_KEYS = {"kind", "regex", "priority", "max_edits", "edit_letters", "pause_max", "max_duration",
         "min_lead", "split_by_distance", "estimate_load"}


def parse_patterns(data: dict[str, Any], source: str) -> list[Pattern]:
    items = data.get("pattern")
    if not isinstance(items, list) or not items:
        raise PatternError(f"{source}: expected one or more [[pattern]] tables")
    if len(items) > PATTERNS_MAX:
        raise PatternError(f"{source}: {len(items)} patterns (at most {PATTERNS_MAX})")
    out = [_parse_pattern(it, f"{source}: pattern[{i}]") for i, it in enumerate(items)]
    states = sum(len(p.automaton.sym) - 1 for p in out)
    if states > FILE_STATES_MAX:
        raise PatternError(f"{source}: {states} event letters in all patterns together (at "
                           f"most {FILE_STATES_MAX})")
    kinds = [p.kind for p in out]
    if len(set(kinds)) != len(kinds):
        raise PatternError(f"{source}: pattern kinds must be unique, got {kinds}")
    return sorted(out, key=lambda p: -p.priority)


def _parse_pattern(it: object, where: str) -> Pattern:
    """One [[pattern]] table, checked key by key."""
    if not isinstance(it, dict):
        raise PatternError(f"{where}: expected a table")
    unknown = set(it) - _KEYS
    if unknown:
        raise PatternError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}")
    for key, typ in (("kind", "a string"), ("regex", "a string"), ("priority", "an integer")):
        v = it.get(key)
        if not (isinstance(v, str) if typ == "a string" else type(v) is int):
            raise PatternError(f"{where}: '{key}' must be {typ}, got {v!r:.40}")
    if not -PRIORITY_MAX <= it["priority"] <= PRIORITY_MAX:
        raise PatternError(f"{where}: 'priority' must lie in {-PRIORITY_MAX} to "
                           f"{PRIORITY_MAX}, got {it['priority']:.3g}")
    if not _KIND.fullmatch(it["kind"]):
        raise PatternError(f"{where}: 'kind' must be 1-58 of a-z 0-9 _ beginning with a "
                           f"letter (the collector's rule for a cycle's kind), got "
                           f"{it['kind']!r}")
    kw: dict[str, Any] = {k: it[k] for k in _KEYS if k in it}
    _check_options(kw, where)
    kw["automaton"] = compile_regex(it["regex"], f"{where} ({it['kind']})")
    return Pattern(**kw)


def _check_options(kw: dict[str, Any], where: str) -> None:
    """The optional keys: durations to floats, edits and their letters in range."""
    for key in ("pause_max", "max_duration", "min_lead"):
        if key in kw:
            v = kw[key]
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0 <= v <= 1e9:
                raise PatternError(f"{where}: '{key}' must be a number of seconds in 0 to "
                                   f"1e9, got {v!r:.40}")
            kw[key] = float(kw[key])
    if not isinstance(kw.get("max_edits", 0), int) or not 0 <= kw.get("max_edits", 0) <= 2:
        raise PatternError(f"{where}: 'max_edits' must be 0, 1 or 2")
    el = kw.get("edit_letters", "fbl")
    if not isinstance(el, str) or not set(el) <= ALPHABET:
        raise PatternError(f"{where}: 'edit_letters' must be letters of a b d f l u")


#: Pattern sets shipped with the package, selectable by name.
BUILTIN = {"default": "patterns.toml", "paper": "paper.toml"}


def load_patterns(path: str | Path | None = None) -> list[Pattern]:
    """Patterns from a TOML file, a built-in set name ("default", "paper"), or the defaults."""
    builtin = path is None or str(path) in BUILTIN
    data, source = read_toml(None if builtin else path, "agent.cycles",
                             BUILTIN[str(path or "default")] if builtin else "",
                             "pattern file", PatternError)
    return parse_patterns(data, source)


def default_patterns() -> list[Pattern]:
    return load_patterns(None)
