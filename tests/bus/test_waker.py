"""The wake-up arithmetic: where a timed sleep aims, when the rest is spun, what is learned."""

from __future__ import annotations

import pytest

from scheduler.bus.waker import (
    MEDIAN_STEP,
    SPIN_MAX,
    WakeTuner,
    uart_handover,
    uart_wire_free,
)

FT = 80 / 9600
TOL = 0.01 * FT


def test_exact_waits_go_to_the_slot() -> None:
    tuner = WakeTuner(learn=False)
    assert tuner.aim(10.0) == 10.0
    assert not tuner.spin(0.0001)
    tuner.overslept(0.001)
    assert tuner.oversleep == 0.0


def test_a_sleep_aims_the_median_wake_up_at_the_slot() -> None:
    tuner = WakeTuner(learn=True)
    tuner.oversleep = 0.00005
    assert tuner.aim(10.0) == pytest.approx(10.0 - 0.00005)


@pytest.mark.parametrize(
    ("remaining", "spun", "why"),
    [
        (0.0, False, "nothing left: go"),
        (0.00005, True, "a wake-up 50 us before the window: spin it"),
        (SPIN_MAX, True, "the bound itself"),
        (SPIN_MAX * 1.01, False, "longer: sleep again"),
        (-0.001, False, "already inside the window"),
    ],
)
def test_only_a_short_stretch_is_spun(remaining: float, spun: bool, why: str) -> None:
    assert WakeTuner(learn=True).spin(remaining) is spun, why


def test_the_learned_oversleep_tracks_the_median_not_the_outliers() -> None:
    tuner = WakeTuner(learn=True)
    # 60 us typical, with one wake-up in twenty 2 ms late (a busy VM).
    samples = [0.002 if i % 20 == 0 else 0.00006 for i in range(2000)]
    for late in samples:
        tuner.overslept(late)
    assert tuner.oversleep == pytest.approx(0.00006, abs=2 * MEDIAN_STEP)


def test_uart_hand_over_half_a_frame_before_the_wire_frees() -> None:
    assert uart_wire_free(5.0, 8, 10 / 9600) == pytest.approx(5.0 + FT)
    assert uart_wire_free(5.0, 0, 10 / 9600) == 5.0
    assert uart_handover(5.0 + FT, FT) == pytest.approx(5.0 + FT / 2)
