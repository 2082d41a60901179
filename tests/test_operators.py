"""The operator column: each cycle names who drove, whatever the chunking."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.operators import KEEP, OperatorTrack
from shared.signals import OperatorColumn, Samples


def shift(n_a: int, n_b: int, dtype=None) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n_a + n_b) * 0.02
    names = np.array(["anna"] * n_a + ["bertil"] * n_b, dtype=dtype)
    return t, names


def coded(names) -> OperatorColumn:
    return OperatorColumn.of(names)


def test_a_shift_change_is_found_at_its_sample():
    t, names = shift(500, 700)
    tr = OperatorTrack()
    tr.update(t, coded(names))
    assert tr.at(0.0) == "anna" and tr.at(9.98) == "anna"
    assert tr.at(10.0) == "bertil" and tr.at(1e6) == "bertil"
    assert tr.at(-1.0) is None   # before the log
    assert OperatorTrack().at(5.0) is None


def test_fixed_width_and_object_columns_agree():
    t, names = shift(300, 300)
    names[100:120] = "carl"
    a, b = OperatorTrack(), OperatorTrack()
    a.update(t, coded(names.astype("U11")))
    b.update(t, coded(names.astype(object)))
    assert a._log == b._log == [(0.0, "anna"), (2.0, "carl"), (2.4, "anna"), (6.0, "bertil")]


@settings(max_examples=60, deadline=None)
@given(names=st.lists(st.sampled_from(["", "anna", "bo", "Östen"]) | st.none(), max_size=60),
       other=st.lists(st.sampled_from(["", "bo", "carl"]), max_size=20))
def test_coded_column_keeps_every_row_s_name(names, other):
    """One code a name (none for "" and None) and back, through a slice, a mask and the
    concatenation of columns coded against other names."""
    want = ["" if n is None else n for n in names]
    col = coded(np.array(names, dtype=object))
    assert col.text().tolist() == want and [col.name(k) for k in range(len(col))] == want
    assert "" not in col.names and len(set(col.names)) == len(col.names)
    assert sorted({n for n in want if n}) == sorted(col.names)
    keep = np.arange(len(want)) % 3 != 1
    assert col[keep].text().tolist() == [n for n, k in zip(want, keep, strict=True) if k]
    assert col[2:5].text().tolist() == want[2:5]
    both = OperatorColumn.concat([col, coded(other), col[1:]])
    assert both.text().tolist() == want + other + want[1:]
    assert len(set(both.names)) == len(both.names) and "" not in both.names


def test_samples_keep_the_coded_column_through_slices_and_concat():
    t, names = shift(3, 2)
    cols = {c: np.zeros(5) for c in ("shaft_speed", "direction", "gear", "lift_angle",
                                     "tilt_angle", "ls_pressure", "fuel_rate")}
    s = Samples.from_columns({"t": t, **cols, "operator": names})
    assert s.operator is not None and s.operator.names == ("anna", "bertil")
    rest = {"t": t[2:], **{c: a[2:] for c, a in cols.items()}}
    whole = Samples.concat([s.slice(0, 2), Samples.from_columns(rest, coded(["bo", "", "c"]))])
    assert whole.operator is not None
    assert whole.operator.text().tolist() == ["anna", "anna", "bo", "", "c"]
    # a part without the column: the whole has none
    assert Samples.concat([s.slice(0, 2), Samples.from_columns(rest)]).operator is None
    # a coded column given as a column (a copy of a chunk's columns, as bench makes its
    # 10-hour log) is kept as it is, not taken for a sequence of rows
    again = Samples.from_columns({"t": t, **cols, "operator": s.operator})
    assert again.operator is s.operator

    from agent.cli.bench import _repeat
    two = _repeat(s, 2)
    assert two.operator is not None and two.operator.names == ("anna", "bertil")
    assert two.operator.text().tolist() == names.tolist() * 2


def test_empty_cells_are_gaps():
    """Before the first name nobody drove; an empty cell after one is a gap in the
    column (a logger that writes the operator now and then): the operator stays."""
    t = np.arange(10.0)
    tr = OperatorTrack()
    tr.update(t, coded(np.array([""] * 10)))
    assert tr.at(5.0) is None
    tr = OperatorTrack()
    tr.update(t, coded(np.array([None] * 5 + ["anna"] * 5, dtype=object)))
    assert tr.at(2.0) is None and tr.at(7.0) == "anna"
    for text in (["anna"] + [""] * 9, ["anna", "", "", "bo", "", "", "", "", "bo", ""]):
        tr = OperatorTrack()
        tr.update(t, coded(np.array(text)))
        assert [tr.at(x) for x in (0.0, 1.5, 2.5)] == ["anna"] * 3
        assert tr.at(9.5) == ("bo" if "bo" in text else "anna")
    every7 = np.array(["anna" if k % 7 else "" for k in range(7000)])
    tr = OperatorTrack()
    tr.update(np.arange(7000.0), coded(every7))
    assert tr._log == [(1.0, "anna")]
    tr.update(np.arange(7000.0, 7010.0), coded(np.array([""] * 10)))   # a chunk of gaps
    assert tr._log == [(1.0, "anna")] and tr.at(7005.0) == "anna"


def test_repeated_and_backward_times_keep_the_record_ordered():
    t = np.array([0.0, 1.0, 1.0, 2.0, 1.5, 3.0, np.nan, 4.0])
    names = np.array(["a", "a", "b", "b", "c", "c", "d", "d"])
    tr = OperatorTrack()
    tr.update(t, coded(names))
    stamps = [s for s, _ in tr._log]
    assert stamps == sorted(stamps)
    assert tr.at(0.5) == "a" and tr.at(3.5) == "d"


def test_memory_is_bounded_by_the_last_changes():
    t = np.arange(10_000) * 0.1
    names = coded(np.array([f"op{k // 4}" for k in range(10_000)]))    # 2500 changes
    tr = OperatorTrack()
    for i in range(0, len(t), 333):
        tr.update(t[i:i + 333], names[i:i + 333])
    assert KEEP == 1024 and len(tr._log) == KEEP
    assert tr.at(t[-1]) == "op2499" and tr._log[0] == (t[4 * (2500 - KEEP)], "op1476")


@settings(max_examples=40, deadline=None)
@given(cuts=st.lists(st.integers(0, 2000), max_size=30),
       runs=st.lists(st.tuples(st.sampled_from(["anna", "bo", "carl"]), st.integers(1, 80)),
                     min_size=1, max_size=40))
def test_any_chunking_gives_the_record_of_the_whole(cuts, runs):
    text = np.array([n for n, k in runs for _ in range(k)])
    names = coded(text)
    t = np.arange(text.shape[0]) * 0.05
    whole = OperatorTrack()
    whole.update(t, names)
    parts = OperatorTrack()
    edges = sorted({0, len(t), *[c % (len(t) + 1) for c in cuts]})
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        # each chunk coded on its own (other codes for the same names), as a live source
        # gives them: the record must not change
        parts.update(t[a:b], coded(text[a:b]) if a % 2 else names[a:b])
    assert parts._log == whole._log
