"""The wake-up arithmetic: where a timed sleep aims, when the rest is spun, what is learned."""

from __future__ import annotations

import pytest

from scheduler.bus.waker import (
    LEAD_DOWN,
    LEAD_MAX,
    LEAD_UP,
    SPIN_MAX,
    WakeTuner,
    uart_handover,
    uart_wire_free,
)

FT = 80 / 9600
TOL = 0.01 * FT


def test_exact_waits_step_at_the_slot_and_decide_nothing_ahead() -> None:
    tuner = WakeTuner(learn=False)
    assert tuner.step_at(10.0, 9.9999) == 10.0
    assert tuner.window == 0.0
    tuner.ready(-0.001)
    assert tuner.lead == 0.0


@pytest.mark.parametrize(
    ("until", "earliest", "expected", "why"),
    [
        (None, None, None, "nothing to do: until woken"),
        (10.0, None, 10.0, "no frame waits on the line's pace (a deadline, a retry)"),
        (10.0, 9.9999, 9.9999 - 0.0001, "the lead before the soonest start"),
        (10.0, 10.5, 10.0, "never after until (a deadline comes first)"),
    ],
)
def test_a_step_is_run_the_lead_before_its_frame_may_start(
    until: float | None, earliest: float | None, expected: float | None, why: str
) -> None:
    tuner = WakeTuner(learn=True)
    tuner.lead = 0.0001
    assert tuner.step_at(until, earliest) == (
        None if expected is None else pytest.approx(expected)
    ), why


def test_a_step_run_at_its_lead_always_decides() -> None:
    assert 0 < LEAD_MAX < SPIN_MAX
    assert WakeTuner(learn=True).window == SPIN_MAX


def test_the_lead_settles_where_one_frame_in_five_is_ready_late() -> None:
    tuner = WakeTuner(learn=True)
    # From a step's time to its frame being ready: 20-119 us evenly, one in fifty 3 ms
    # (a stall no lead should chase).
    delays = [0.003 if i % 50 == 0 else (20 + (i * 37) % 100) * 1e-6 for i in range(20000)]
    for delay in delays:
        tuner.ready(tuner.lead - delay)
    ordered = sorted(delays)
    p80 = ordered[int(0.8 * len(ordered))]
    assert tuner.lead == pytest.approx(p80, abs=10e-6)
    late = sum(delay > tuner.lead for delay in delays) / len(delays)
    assert 0.15 < late < 0.25


def test_the_lead_is_bounded() -> None:
    tuner = WakeTuner(learn=True)
    for _ in range(round(2 * LEAD_MAX / LEAD_UP)):
        tuner.ready(-0.01)
    assert tuner.lead == LEAD_MAX
    for _ in range(round(2 * LEAD_MAX / LEAD_DOWN)):
        tuner.ready(0.01)
    assert tuner.lead == 0.0
    tuner.ready(None)
    tuner.ready(float("-inf"))  # a frame that waited on nothing (an idle line)
    assert tuner.lead == 0.0


def test_uart_hand_over_half_a_frame_before_the_wire_frees() -> None:
    assert uart_wire_free(5.0, 8, 10 / 9600) == pytest.approx(5.0 + FT)
    assert uart_wire_free(5.0, 0, 10 / 9600) == 5.0
    assert uart_handover(5.0 + FT, FT) == pytest.approx(5.0 + FT / 2)
