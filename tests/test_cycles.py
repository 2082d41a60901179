"""Cycle patterns and the online matcher, on hand-written event words."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from agent.cycles import matcher
from agent.cycles.matcher import Matcher
from agent.cycles.patterns import compile_regex, default_patterns, load_patterns
from agent.events.detector import Event
from shared.errors import PatternError

IMPLEMENTATIONS = [False] + ([True] if matcher.available() else [])


def run(word, patterns=None, optional=(), times=None, letters=None):
    """Feed a word; returns [(kind, word, edits)] and the live states before the flush,
    after checking that the compiled matcher and the Python reference agree."""
    res = []
    for compiled in IMPLEMENTATIONS:
        m = Matcher(patterns or default_patterns(), compiled=compiled)
        out = []
        for i, x in enumerate(word):
            t = float(i) if times is None else times[i]
            lt = x if letters is None or letters[i] is None else letters[i]
            out += m.push(Event(t, lt, i in optional, float(i), 0.0))
        states = m.states()
        out += m.flush()
        res.append(([(o.pattern.kind, o.word, o.cost) for o in out], states))
    assert all(r == res[0] for r in res)
    return res[0]


def accepts(A, word):
    cur = {0}
    for x in word:
        cur = {q for p in cur for q in A.follow[p] if A.sym[q] == x}
    return bool(cur & A.last)


def continuations(A, states, max_len=3):
    """The words of length <= max_len that lead from ``states`` to acceptance."""
    found = set()
    for n in range(1, max_len + 1):
        for w in itertools.product("abdflu", repeat=n):
            cur = set(states)
            for x in w:
                cur = {q for p in cur for q in A.follow[p] if A.sym[q] == x}
            if cur & A.last:
                found.add("".join(w))
    return found


PAPER = {p.kind: p for p in load_patterns("paper")}


def test_paper_regexes_accept_their_figures():
    L, C, D = (PAPER[k].automaton for k in ("loading", "cleaning", "dormant"))
    for w in ("flbfub", "flbfbu", "fllllbfub", "flbfbfbfub"):
        assert accepts(L, w), w
    for w in ("flbub", "flbfu", "lbfub", "flbfubb"):
        assert not accepts(L, w), w
    for w in ("fub", "fbu", "flub", "fllbu"):
        assert accepts(C, w), w
    assert accepts(D, "da") and accepts(D, "ddda") and not accepts(D, "d")


def test_paper_example_flbfb_leaves_loading_q3_q6_and_cleaning_q3():
    """Section 4.2: after flbfb the loading automaton is in q3 (expects f...) and in
    q6 (expects u); the cleaning automaton in its q3 (expects u)."""
    pats = list(PAPER.values())
    _, states = run("flbfb", pats)
    by_kind = {}
    for s in states:
        by_kind.setdefault(s.kind, set()).add(s.state)
    L, C = PAPER["loading"].automaton, PAPER["cleaning"].automaton
    loading = sorted(by_kind["loading"], key=lambda q: L.to_accept[q])
    assert len(loading) == 2
    q6, q3 = loading
    assert continuations(L, {q6}, 1) == {"u"}                  # q6 -u-> q7
    assert {"fub", "fbu"} <= continuations(L, {q3}, 3)         # q3 -f-> q4 -> q7
    assert continuations(C, by_kind["cleaning"], 1) == {"u"}  # cleaning q3 -u-> q4


def test_paper_example_flbfub_is_one_loading_cycle_not_a_cleaning():
    for pats in (list(PAPER.values()), default_patterns()):
        cycles, _ = run("flbfubf", pats)
        assert cycles == [("loading", "flbfub", 0)]


def test_priority_and_segmentation():
    cycles, _ = run("dafllbfbufubfbudaf")
    assert [c[:2] for c in cycles] == [("dormant", "da"), ("loading", "fllbfbu"),
                                       ("cleaning", "fub"), ("cleaning", "fbu"),
                                       ("dormant", "da")]


def test_short_stop_inside_a_long_loading_is_absorbed():
    """Paper 5.1: d ... a after the second f broke three long loading cycles."""
    times = [0, 10, 12, 15, 20, 40, 55, 80, 82, 90]
    word = "flbfdaubfl"
    assert run(word, list(PAPER.values()), times=times)[0] == [("dormant", "da", 0),
                                                               ]
    cycles, _ = run(word, times=times)
    assert cycles[0] == ("loading", "flbfdaub", 0)


def test_long_pause_is_not_absorbed():
    times = [0, 10, 12, 15, 20, 400, 410, 412, 420]
    cycles, _ = run("flbfdaubf", times=times)
    assert ("loading", "flbfdaub", 0) not in cycles
    assert ("dormant", "da", 0) in cycles


def test_missing_loading_event_is_repaired_by_one_edit():
    """Paper 5.1: seven of eight missed loading cycles lacked their l."""
    cycles, _ = run("fbfubf")
    assert cycles == [("loading", "fbfub", 1)]
    assert run("fbfubf", list(PAPER.values()))[0] == [("cleaning", "fub", 0)]


def test_an_unloading_is_never_invented():
    cycles, _ = run("flbfbf")
    assert cycles == []


def test_reversal_candidates_restore_a_rolled_back_cycle():
    """Rolling back with forward selected hides b and f; candidates 'bf' restore them."""
    word = "flxxubf"
    lt = [None, None, "bf", "bf", None, None, None]
    cycles, _ = run(word, optional={2, 3}, letters=lt)
    assert cycles == [("loading", "flbfub", 0)]
    # unused candidates cost nothing and add no letters
    cycles, _ = run("fxlbfubf", optional={1}, letters=[None, "bf"] + [None] * 6)
    assert cycles == [("loading", "flbfub", 0)]


def test_no_cycles_invented_in_unspecified_driving():
    """Random travel: reversals, boom moves (l), stops, but never an unloading."""
    rng = np.random.default_rng(0)
    word = "".join(rng.choice(list("fbfbl"), 2000))
    assert run(word)[0] == []


@pytest.mark.parametrize("regex,needle", [
    ("", "empty regular expression"),
    ("f(lb", "missing ')'"),
    ("f x b", "'x' is not an event letter"),
    ("*f", "nothing to repeat"),
    ("f*", "matches the empty word"),
    ("f||b", "empty alternative"),
])
def test_bad_regex_is_reported(regex, needle):
    with pytest.raises(PatternError, match=None) as ei:
        compile_regex(regex, "patterns.toml: pattern[0]")
    assert needle in str(ei.value)


def test_new_cycle_type_from_the_pattern_file_alone(tmp_path):
    """A pattern file with an extra cycle type (here: stockpiling, a bucket tipped
    forward onto the pile without reversing first) needs no code change."""
    text = (tmp_path / "base.toml")
    from importlib import resources
    base = resources.files("agent.cycles").joinpath("patterns.toml").read_text()
    text.write_text(base + '\n[[pattern]]\nkind = "stockpiling"\nregex = "f l+ u b"\n'
                    "priority = 25\n")
    pats = load_patterns(text)
    assert [p.kind for p in pats] == ["loading", "stockpiling", "cleaning", "dormant"]
    cycles, _ = run("fllubf", pats)
    assert cycles == [("stockpiling", "fllub", 0)]
    assert run("fllubf")[0] == [("cleaning", "fllub", 0)]


def test_pattern_file_errors(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text('[[pattern]]\nkind = "x"\nregex = "f b"\npriority = "high"\n')
    with pytest.raises(PatternError, match="'priority' must be an integer"):
        load_patterns(p)
    p.write_text('[[pattern]]\nkind = "x"\nregex = "f b"\npriority = 1\ncolour = 3\n')
    with pytest.raises(PatternError, match="unknown key"):
        load_patterns(p)


# a user's pattern whose accepting state can go on (more u's may follow) and that absorbs
# stops: a stop after its last event is not part of it, whatever may come after the stop
CONTINUING = """
[[pattern]]
kind = "stockpiling"
regex = "f l+ u+"
priority = 30
pause_max = 60.0

[[pattern]]
kind = "dormant"
regex = "d+ a"
priority = 10
"""


@pytest.mark.parametrize("compiled", [False] + ([True] if matcher.available() else []))
@pytest.mark.parametrize("spec, want", [
    # the stop after the cycle is a dormant cycle of its own, not the cycle's tail
    ("f@0 l@2 u@5 d@8 a@20 f@40", [("stockpiling", "flu"), ("dormant", "da")]),
    ("f@0 l@2 u@5 u@6 d@8 a@20 b@25 f@40", [("stockpiling", "fluu"), ("dormant", "da")]),
    # a stop inside it (another u follows) is still absorbed
    ("f@0 l@2 u@5 d@8 a@20 u@22 f@40", [("stockpiling", "fludau")]),
])
def test_a_stop_after_a_continuing_cycle_is_not_absorbed(tmp_path, compiled, spec, want):
    p = tmp_path / "patterns.toml"
    p.write_text(CONTINUING)
    m = Matcher(load_patterns(p), compiled=compiled)
    out = []
    for tok in spec.split():
        x, t = tok.split("@")
        out += m.push(Event(float(t), x, False, float(t), 0.0))
    out += m.flush()
    assert [(o.pattern.kind, o.word) for o in out] == want
