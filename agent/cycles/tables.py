"""The patterns' automata as transition tables: what the matcher's thread sets step
through (PyThreads reads the per-letter dictionaries, the compiled thread set the same
tables packed per event code by ``pattern_tables``)."""

from __future__ import annotations

from typing import NamedTuple

from agent.accel.seam import CODE, EVENT_LETTERS
from agent.cycles.patterns import Pattern

__all__ = ["PatternTable", "Table", "pattern_tables", "transition_tables"]

#: Per pattern, per state: letter -> the states reached
Table = list[list[dict[str, tuple[int, ...]]]]


def transition_tables(patterns: list[Pattern]) -> tuple[Table, Table]:
    """Per pattern and state: letter -> next states, and letter -> states reached by
    skipping one expected edit letter before reading the letter."""
    step_tab: Table = []
    skip_tab: Table = []
    for p in patterns:
        A = p.automaton
        # dicts as ordered sets: a state reached by skipping either of two letters is
        # listed once (the same thread twice; a list of each would grow with the cube of
        # the states)
        step: list[dict[str, dict[int, None]]] = [{} for _ in A.sym]
        skip: list[dict[str, dict[int, None]]] = [{} for _ in A.sym]
        for q0 in range(len(A.sym)):
            for q in A.follow[q0]:
                step[q0].setdefault(A.sym[q], {})[q] = None
                if A.sym[q] in p.edit_letters:
                    for r in A.follow[q]:
                        skip[q0].setdefault(A.sym[r], {})[r] = None
        step_tab.append([{k: tuple(v) for k, v in d.items()} for d in step])
        skip_tab.append([{k: tuple(v) for k, v in d.items()} for d in skip])
    return step_tab, skip_tab


class PatternTable(NamedTuple):
    """One pattern as the compiled thread set reads it (fastmatch.c ``new``); the
    per-letter rows are indexed by event code (seam.EVENT_LETTERS)."""

    priority: int
    max_edits: int
    pause_max: float
    max_duration: float
    min_lead: float
    edit_codes: list[int]
    accept: list[bool]          # per state
    follows: list[bool]         # per state: it can go on
    step: list[list[list[int]]]  # per state, per one-letter code: next states
    skip: list[list[list[int]]]  # ... reached by skipping one expected edit letter


def pattern_tables(patterns: list[Pattern]) -> list[PatternTable]:
    """The patterns as the compiled thread set reads them."""
    step_tab, skip_tab = transition_tables(patterns)
    single = [x for x in EVENT_LETTERS if len(x) == 1]
    tabs = []
    for pi, p in enumerate(patterns):
        A = p.automaton
        states = range(len(A.sym))
        tabs.append(PatternTable(
            p.priority, p.max_edits, float(p.pause_max), float(p.max_duration),
            float(p.min_lead),
            [CODE[x] for x in EVENT_LETTERS if x in p.edit_letters],
            [q in A.last for q in states], [bool(A.follow[q]) for q in states],
            [[list(step_tab[pi][q].get(x, ())) for x in single] for q in states],
            [[list(skip_tab[pi][q].get(x, ())) for x in single] for q in states]))
    return tabs
