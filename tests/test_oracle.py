"""The matcher against an independent oracle: the paper's figures 6-8 drawn as automata
(state by state, as in the figures, with automata-lib's NFA), read stepwise over random
event words. After every event the states the matcher holds for each pattern (threads
of the Glushkov automata compiled from the regular expressions) must be, up to the
language each state still accepts, the states of the figure consistent with the events
since the last cycle the matcher accepted (section 4.2: after "flbfb", loading q3 and
q6, cleaning q3)."""

from __future__ import annotations

import pytest
from automata.base.exceptions import RejectionException
from automata.fa.nfa import NFA
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.cycles import matcher as matcher_mod
from agent.cycles.matcher import Matcher
from agent.cycles.patterns import load_patterns
from agent.events.detector import Event

MATCHERS = [False] + ([True] if matcher_mod.available() else [])
SIGMA = "abdflu"

#: the figures' transitions, (state, letter, next state), and their accepting states
FIGURES = {
    "loading": ([("q0", "f", "q1"), ("q1", "l", "q2"), ("q2", "l", "q2"), ("q2", "b", "q3"),
                 ("q3", "f", "q4"), ("q4", "b", "q3"), ("q4", "u", "q5"), ("q5", "b", "q7"),
                 ("q4", "b", "q6"), ("q6", "u", "q7")], {"q7"}),            # figure 6
    "cleaning": ([("q0", "f", "q1"), ("q1", "l", "q1"), ("q1", "u", "q2"), ("q2", "b", "q4"),
                  ("q1", "b", "q3"), ("q3", "u", "q4")], {"q4"}),           # figure 7
    "dormant": ([("q0", "d", "q1"), ("q1", "d", "q1"), ("q1", "a", "q2")], {"q2"}),  # fig. 8
}


def _delta(edges):
    out: dict[str, dict[str, set[str]]] = {}
    for q, x, r in edges:
        out.setdefault(q, {}).setdefault(x, set()).add(r)
        out.setdefault(r, {})
    return out


class Figure:
    """A figure as an automata-lib NFA, and one that starts anew at every event (a loop
    on an extra start state 's'): reading the events since the last accepted cycle
    stepwise gives the figure's states consistent with some suffix of them."""

    def __init__(self, edges, final) -> None:
        d = _delta(edges)
        self.delta = d
        self.final = frozenset(final)
        self.nfa = NFA(states=set(d), input_symbols=set(SIGMA), initial_state="q0",
                       final_states=set(final),
                       transitions={q: {x: set(r) for x, r in t.items()} for q, t in d.items()})
        anew = {q: {x: set(r) for x, r in t.items()} for q, t in d.items()}
        anew["s"] = {x: {"s"} | d["q0"].get(x, set()) for x in SIGMA}
        self.anywhere = NFA(states=set(d) | {"s"}, input_symbols=set(SIGMA),
                            initial_state="s", final_states=set(final), transitions=anew)

    def consistent(self, word: str) -> frozenset[str]:
        """States after the last letter of ``word`` over all its suffixes, without the
        start state, nor accepting states the figure cannot leave (a cycle ends there)."""
        steps: list = [frozenset({"s"})]
        try:
            for states in self.anywhere.read_input_stepwise(word):
                steps.append(states)
        except RejectionException:   # raised at the end when the last states don't accept
            pass
        last = steps[-1]
        return frozenset(q for q in last - {"s"}
                         if not (q in self.final and not self.delta[q]))


FIG = {k: Figure(*v) for k, v in FIGURES.items()}
PAPER = {p.kind: p for p in load_patterns("paper")}


def equivalent(pattern, held: set[int], fig: Figure, oracle: frozenset[str]) -> bool:
    """Do the matcher's states ``held`` of ``pattern`` and the figure's ``oracle`` states
    accept the same words from here on? (subset construction on both at once; a state of
    the figure may stand for several Glushkov states: figure 6's q4 is the f of "(f b)*"
    and the last f)"""
    A = pattern.automaton
    seen, todo = set(), [(frozenset(held), frozenset(oracle))]
    while todo:
        G, O = todo.pop()
        if (G, O) in seen:
            continue
        seen.add((G, O))
        if bool(G & A.last) != bool(O & fig.final):
            return False
        for x in SIGMA:
            G2 = frozenset(q for p in G for q in A.follow[p] if A.sym[q] == x)
            O2 = frozenset(r for p in O for r in fig.delta[p].get(x, ()))
            if G2 or O2:
                todo.append((G2, O2))
    return True


def same_states(kind: str, held: set[int], oracle: frozenset[str]) -> bool:
    return equivalent(PAPER[kind], held, FIG[kind], oracle)


def check(word: str, compiled: bool) -> None:
    m = Matcher(list(PAPER.values()), compiled=compiled)
    since = 0        # first event after the last accepted cycle
    for i, x in enumerate(word):
        for c in m.push(Event(float(i), x, False, 0.0, 0.0)):
            since = max(since, c.last_idx + 1)
        held: dict[str, set[int]] = {k: set() for k in PAPER}
        for s in m.states():
            held[s.kind].add(s.state)
        for kind in PAPER:
            oracle = FIG[kind].consistent(word[since:i + 1])
            assert same_states(kind, held[kind], oracle), (word[:i + 1], kind, held, oracle)


def test_the_figures_accept_what_the_paper_says():
    assert FIG["loading"].nfa.accepts_input("flbfub")
    assert FIG["loading"].nfa.accepts_input("fllbfbfbu")
    assert not FIG["loading"].nfa.accepts_input("fbfub")
    assert FIG["cleaning"].nfa.accepts_input("fllbu")
    assert FIG["dormant"].nfa.accepts_input("ddda")


def test_after_flbfb_loading_q3_q6_and_cleaning_q3():
    """Section 4.2's own example, through the oracle and the matcher."""
    assert FIG["loading"].consistent("flbfb") == {"q3", "q6"}
    assert FIG["cleaning"].consistent("flbfb") == {"q3"}
    for compiled in MATCHERS:
        check("flbfb", compiled)


@pytest.mark.parametrize("compiled", MATCHERS)
@settings(max_examples=150, deadline=None)
@given(word=st.text(alphabet=SIGMA, min_size=1, max_size=30))
def test_matcher_states_are_the_figures_states_on_random_words(compiled, word):
    check(word, compiled)


@pytest.mark.parametrize("compiled", MATCHERS)
@settings(max_examples=150, deadline=None)
@given(word=st.lists(st.sampled_from(["f", "l", "b", "u", "d", "a", "fb", "ub", "bu",
                                      "flbfub", "fllbfbfub", "flub", "fbu", "dda"]),
                     min_size=1, max_size=12).map("".join))
def test_matcher_states_on_words_near_the_cycles(compiled, word):
    """Random words built of cycle fragments, so that the accepting paths are exercised
    (purely random words rarely complete a loading cycle)."""
    check(word, compiled)
