"""The short document diff: one line per changed field, lists matched by content."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scheduler.store.diff import diff_documents, same

CASES: list[tuple[str, Any, Any, list[str]]] = [
    ("identical documents", {"a": 1}, {"a": 1}, []),
    ("a changed value", {"dwell": "10s"}, {"dwell": "15s"}, ['~ dwell: "10s" -> "15s"']),
    ("an added key", {"a": 1}, {"a": 1, "jitter": "2s"}, ['+ jitter: "2s"']),
    ("a removed key", {"a": 1, "seed": 7}, {"a": 1}, ["- seed: 7"]),
    (
        "a nested change has a dotted path",
        {"schedule": {"window": {"from": "22:00"}}},
        {"schedule": {"window": {"from": "21:00"}}},
        ['~ schedule.window.from: "22:00" -> "21:00"'],
    ),
    (
        "an inserted step is one line, not every later step",
        {"steps": [{"goto": 1}, {"goto": 2}, {"goto": 3}]},
        {"steps": [{"goto": 1}, {"goto": 9}, {"goto": 2}, {"goto": 3}]},
        ['+ steps[1]: {"goto": 9}'],
    ),
    (
        "a step changed in place is diffed inside",
        {"steps": [{"goto": 1, "dwell": "5s"}, {"goto": 2}]},
        {"steps": [{"goto": 1, "dwell": "6s"}, {"goto": 2}]},
        ['~ steps[0].dwell: "5s" -> "6s"'],
    ),
    ("a removed step", {"steps": [1, 2, 3]}, {"steps": [1, 3]}, ["- steps[1]: 2"]),
    ("true is not 1", {"random": 1}, {"random": True}, ["~ random: 1 -> true"]),
    ("1 is not 1.0", {"lat": 1}, {"lat": 1.0}, ["~ lat: 1 -> 1.0"]),
    ("a whole document of another type", [1], {"a": 1}, ['~ (document): [1] -> {"a": 1}']),
    (
        "long values are cut",
        {"d": "x"},
        {"d": "y" * 80},
        ['~ d: "x" -> "' + "y" * 56 + "..."],
    ),
]


@pytest.mark.parametrize(
    ("old", "new", "expected"), [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_diff_lines(old: Any, new: Any, expected: list[str]) -> None:
    assert diff_documents(old, new) == expected


def test_a_long_diff_is_cut_and_says_how_much_is_left() -> None:
    old = {f"k{i}": i for i in range(20)}
    new = {f"k{i}": i + 1 for i in range(20)}
    lines = diff_documents(old, new, limit=5)
    assert lines[:4] == ["~ k0: 0 -> 1", "~ k1: 1 -> 2", "~ k2: 2 -> 3", "~ k3: 3 -> 4"]
    assert lines[4] == "... and 16 more"


JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-5, 5) | st.text(max_size=3),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=2), inner, max_size=4)
    ),
    max_leaves=12,
)


@settings(max_examples=200, deadline=None)
@given(JSON, JSON)
def test_a_diff_is_empty_exactly_when_the_documents_are_the_same(old: Any, new: Any) -> None:
    assert (diff_documents(old, new, limit=1000) == []) == same(old, new)
