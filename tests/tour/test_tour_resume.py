"""Resuming an occurrence part-way: the step that should be running and the next one."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tourkit import NIGHT, load

from scheduler.errors import TourError
from scheduler.protocol import describe
from scheduler.tour.calendar import Occurrence
from scheduler.tour.compiler import END_STEP, compile_occurrence
from scheduler.tour.model import Tour
from scheduler.tour.resume import resume, resume_all

SITE = load({}).site
START = datetime(2026, 1, 5, 22, 0, tzinfo=UTC)
NIGHT_OCC = Occurrence(START, START + timedelta(hours=8))
# One round: goto 3 (3 s transit + 10 s) | patrol 1 for 20 s | goto 4 (3 s + 5 s) = 41 s.
TOUR = Tour.model_validate(
    {
        "name": "walk",
        "cameras": ["gate", "yard"],
        "stagger": "5s",
        "schedule": NIGHT,
        "steps": [{"goto": 3}, {"patrol": 1, "for": "20s"}, {"goto": 4, "dwell": "5s"}],
    }
)


def at(seconds: float) -> datetime:
    return START + timedelta(seconds=seconds)


@pytest.mark.parametrize(
    ("seconds", "running", "next_step", "due", "why"),
    [
        (5, (0, 0), (0, 1), 13, "inside the first goto: the patrol is next"),
        (13, (0, 1), (0, 1), 13, "exactly at a step's start: that step is due now"),
        # The patrol's stop is at 4215; the goto after it waits out the stop's copies.
        (4200, (102, 1), (102, 2), 4215.109, "a restart at 23:10: round 102, mid-patrol"),
        (-60, None, (0, 0), 0, "before the window opens: the first step"),
    ],
)
def test_where_the_gate_camera_stands(
    seconds: float,
    running: tuple[int, int] | None,
    next_step: tuple[int, int],
    due: float,
    why: str,
) -> None:
    point = resume(SITE, TOUR, NIGHT_OCC, at(seconds), camera="gate")
    assert (
        None if point.running is None else (point.running.round, point.running.step)
    ) == running, why
    assert point.next is not None
    assert (point.next.round, point.next.step) == next_step, why
    assert point.next_due == at(due)
    assert point.wait_s == pytest.approx(max(0.0, due - seconds))
    first = point.remainder.commands[0]
    assert first.offset_s == due
    assert (first.tag.round, first.tag.step) == next_step


def test_the_remainder_is_the_tail_of_the_plan_from_the_next_step() -> None:
    point = resume(SITE, TOUR, NIGHT_OCC, at(4200), camera="gate")
    full = compile_occurrence(SITE, TOUR, NIGHT_OCC).for_camera("gate").commands
    # The running patrol's stop (at 4215, its end) belongs to the step being skipped:
    # the engine stopped the camera when it took over, so only later steps remain.
    skipped = (102, 1)
    tail = [c for c in full if c.offset_s >= 4215 and (c.tag.round, c.tag.step) != skipped]
    assert list(point.remainder.commands) == tail
    assert describe(point.remainder.commands[0].command) == "goto 4"
    assert point.remainder.commands[-1].tag.step == END_STEP
    assert point.remainder.spans[0] == point.next


def test_a_staggered_camera_in_its_lead_in() -> None:
    point = resume(SITE, TOUR, NIGHT_OCC, at(2), camera="yard")
    assert point.running is None
    assert point.next is not None
    assert point.next_due == at(5)


def test_after_the_window_nothing_is_left() -> None:
    point = resume(SITE, TOUR, NIGHT_OCC, at(8 * 3600 + 1), camera="gate")
    assert (point.running, point.next, point.next_due, point.wait_s) == (None, None, None, None)
    assert point.remainder.commands == ()


def test_resume_all_cameras_at_once() -> None:
    points = resume_all(SITE, TOUR, NIGHT_OCC, at(20))
    assert sorted(points) == ["gate", "yard"]
    # gate: goto 0..13, patrol 13..33, and its goto 4 a stop's spacing (109 ms) later.
    assert points["gate"].next_due == at(33.109)
    # yard starts 5 s later with a 1 s transit: goto 5..16, patrol 16..36.
    assert points["yard"].next_due == at(36.109)


def test_a_naive_instant_is_refused() -> None:
    with pytest.raises(TourError, match="aware"):
        resume(SITE, TOUR, NIGHT_OCC, datetime(2026, 1, 5, 23, 0), camera="gate")


RANDOM = Tour.model_validate(
    {
        "name": "shuffle",
        "cameras": ["gate"],
        "schedule": NIGHT,
        "random": True,
        "jitter": "3s",
        "steps": [{"goto": p} for p in range(1, 7)],
    }
)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 8 * 3600 * 1000 - 1))
def test_resuming_a_random_tour_gives_the_plan_that_was_running(offset_ms: int) -> None:
    instant = START + timedelta(milliseconds=offset_ms)
    point = resume(SITE, RANDOM, NIGHT_OCC, instant, camera="gate")
    plan = compile_occurrence(SITE, RANDOM, NIGHT_OCC)
    running, following = point.running, point.next
    assert running is not None
    assert following is not None
    assert running.start_s <= offset_ms / 1000 < running.end_s
    if running.start_s == offset_ms / 1000:
        assert following == running  # a step starting now is due now
    else:
        assert following.start_s == running.end_s
    skipped = None if following == running else (running.round, running.step)
    assert list(point.remainder.commands) == [
        c
        for c in plan.commands
        if c.offset_s >= following.start_s and (c.tag.round, c.tag.step) != skipped
    ]
