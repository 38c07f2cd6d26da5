"""What a reload changes and plans again: a table of definition edits."""

from __future__ import annotations

import pytest

from scheduler.engine.changes import DefinitionChanges, definition_changes, routine_in
from scheduler.tour.loader import load_texts
from scheduler.tour.model import Bundle

from .test_topology import SITE  # two buses: two cameras on main, one on yard

ROUTINES = """\
tours:
  night:
    cameras: [gate]
    schedule: {window: {from: "22:00", to: "06:00"}}
    steps: [{goto: 2, dwell: 10s}]
  sheds:
    cameras: [shed]
    schedule: {window: {from: "22:00", to: "06:00"}}
    end: stay
    steps: [{goto: 3, dwell: 10s}]
jobs:
  rinse:
    cameras: [quay]
    schedule: {at: "03:00"}
    end: stay
    steps: [{wiper: 8s}]
alarms:
  pir:
    on: {event: pir}
    cameras: [gate]
    goto: {gate: 4}
    hold: 2m
"""
EVERY = frozenset({"night", "sheds", "rinse"})


def bundle_of(routines: str) -> Bundle:
    return load_texts({"site.yaml": SITE, "r.yaml": routines})


@pytest.mark.parametrize(
    ("edit", "live", "touched", "changed", "again"),
    [
        ((), EVERY, (), (), ()),  # nothing changed, everything runs: nothing to do
        ((), {"night"}, (), (), ("rinse", "sheds")),  # the idle ones are planned again
        (("dwell: 10s}]\n  sheds", "dwell: 20s}]\n  sheds"), EVERY, (), ("night",), ("night",)),
        (("goto: {gate: 4}", "goto: {gate: 5}"), EVERY, (), ("pir",), ("pir",)),
        (('at: "03:00"', 'at: "04:00"'), EVERY, (), ("rinse",), ("rinse",)),
        ((), EVERY, ("yard",), (), ("sheds",)),  # a reopened bus: what drives it restarts
        ((), EVERY, ("main",), (), ("night", "rinse")),
    ],
)
def test_what_a_reload_changes(
    edit: tuple[str, str] | tuple[()],
    live: frozenset[str] | set[str],
    touched: tuple[str, ...],
    changed: tuple[str, ...],
    again: tuple[str, ...],
) -> None:
    old = bundle_of(ROUTINES)
    new = bundle_of(ROUTINES.replace(*edit) if edit else ROUTINES)
    got = definition_changes(old, new, live=live, touched=set(touched))
    assert got == DefinitionChanges(changed, frozenset(again))


def test_a_routine_gone_or_new_counts_as_changed() -> None:
    old = bundle_of(ROUTINES)
    start = ROUTINES.index("  sheds:")
    end = ROUTINES.index("jobs:")
    without = ROUTINES[:start] + ROUTINES[end:]
    new = bundle_of(without)
    assert routine_in(new, "sheds") is None
    gone = definition_changes(old, new, live=EVERY, touched=set())
    assert gone.changed == ("sheds",)
    came = definition_changes(new, old, live=EVERY - {"sheds"}, touched=set())
    assert came.changed == ("sheds",)
    assert "sheds" in came.again


def test_routine_in_finds_tours_and_jobs_by_name() -> None:
    bundle = bundle_of(ROUTINES)
    night, rinse = routine_in(bundle, "night"), routine_in(bundle, "rinse")
    assert night is not None and night.name == "night"
    assert rinse is not None and rinse.name == "rinse"
    assert routine_in(bundle, "pir") is None  # an alarm is no routine
