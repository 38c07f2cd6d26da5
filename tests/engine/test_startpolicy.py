"""The start policy, pure: given the definitions, an instant and what already ran,
what the engine joins, runs once, or skips (and why)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest

from scheduler.engine.startpolicy import Join, Skip, firing, joins
from scheduler.engine.testing import SITE
from scheduler.tour.calendar import Occurrence
from scheduler.tour.loader import load_texts
from scheduler.tour.model import Bundle

ROUTINES = """\
tours:
  night:
    cameras: [gate]
    schedule: {window: {from: "22:00", to: "06:00"}}
    steps: [{goto: 2, dwell: 10s}]
jobs:
  rinse:
    cameras: [quay]
    schedule: {at: "03:00"}
    end: stay
    steps: [{wash: 8s}]
"""
DAY = datetime(2026, 3, 2, tzinfo=UTC)
GRACE = 300.0


@pytest.fixture(scope="module")
def bundle() -> Bundle:
    return load_texts({"site.yaml": SITE.replace("PORT", "sim://policy"), "r.yaml": ROUTINES})


def decide(bundle: Bundle, wall: datetime, ran: bool = False) -> dict[str, Join | Skip]:
    out = joins(bundle, wall, ran_since=lambda name, start: ran, grace_s=GRACE)
    return {d.routine.name: d for d in out}


@pytest.mark.parametrize(
    ("wall", "ran", "expected", "why"),
    [
        (DAY.replace(hour=12), False, (None, "skip"), "midday: the job missed, and said so"),
        (DAY.replace(hour=12), True, (None, None), "midday: the job ran, nothing to say"),
        (DAY.replace(hour=23), True, ("join", None), "the night window is open"),
        (DAY.replace(hour=3, second=4), False, ("join", "join"), "the wash still running"),
        (DAY.replace(hour=3, minute=2), False, ("join", "now"), "missed 2 min ago: run once"),
        (DAY.replace(hour=3, minute=2), True, ("join", None), "it ran: nothing to catch up"),
        (DAY.replace(hour=3, minute=30), False, ("join", "skip"), "missed past the grace"),
        (DAY.replace(hour=23), False, ("join", "skip"), "last night's job missed, said so"),
    ],
)
def test_what_runs_at_start(
    bundle: Bundle, wall: datetime, ran: bool, expected: tuple[str | None, ...], why: str
) -> None:
    decided = decide(bundle, wall, ran)

    def word(name: str) -> str | None:
        d = decided.get(name)
        if d is None:
            return None
        if isinstance(d, Skip):
            return "skip"
        return "now" if d.now else "join"

    assert (word("night"), word("rinse")) == expected, why


def test_a_skip_says_by_how_much_and_the_grace(bundle: Bundle) -> None:
    skip = decide(bundle, DAY.replace(hour=3, minute=30))["rinse"]
    assert isinstance(skip, Skip)
    assert skip.why == (
        "skipped rinse due at 2026-03-02T03:00:00+00:00: missed by 1800 s, "
        "more than the misfire grace of 300 s"
    )


def test_only_limits_the_routines_looked_at(bundle: Bundle) -> None:
    out = joins(
        bundle,
        DAY.replace(hour=3, second=4),
        ran_since=lambda n, s: False,
        grace_s=GRACE,
        only={"rinse"},
    )
    assert [d.routine.name for d in out] == ["rinse"]


@pytest.mark.parametrize(
    ("late_s", "is_window", "expected", "why"),
    [
        (0.2, False, "join", "on time"),
        (30.0, False, "now", "late within the grace: once, from now"),
        (400.0, False, "skip", "past the grace"),
        (3600.0, True, "join", "a window is joined however late"),
        (9 * 3600.0, True, "skip", "a window fired after its close"),
    ],
)
def test_what_a_trigger_runs(
    bundle: Bundle, late_s: float, is_window: bool, expected: str, why: str
) -> None:
    start = DAY.replace(hour=22)
    occ = Occurrence(start, start + timedelta(hours=8)) if is_window else Occurrence(start)
    routine = bundle.tours["night"] if is_window else bundle.jobs["rinse"]
    d = firing(
        routine, occ, is_window=is_window, wall=start + timedelta(seconds=late_s), grace_s=GRACE
    )
    got = "skip" if isinstance(d, Skip) else ("now" if d.now else "join")
    assert got == expected, why
    assert isinstance(d, Join) or d.loud, "a skipped trigger is a warning"
