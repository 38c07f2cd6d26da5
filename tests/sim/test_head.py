"""The simulated head's physics: speed curves, pan wrap, transit, patrol timing.

Expected numbers are worked out by hand from the documented model (pan 0.5-100 deg/s
and tilt 0.5-60 deg/s geometric; tilt stops -90/+30; go-to at pan 100, tilt 60 deg/s).
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from scheduler.sim.head import (
    Drive,
    Pose,
    Tour,
    Transit,
    pan_delta,
    pan_speed_deg_s,
    tilt_speed_deg_s,
    to_count,
    transit_time,
    wrap_pan,
)


@pytest.mark.parametrize(
    ("byte", "deg_s", "why"),
    [
        (0x00, 0.5, "slowest pan"),
        (0x40, 100.0, "fastest pan"),
        (0x20, 0.5 * math.sqrt(200.0), "half way on a geometric curve"),
    ],
)
def test_pan_speed_curve(byte: int, deg_s: float, why: str) -> None:
    assert pan_speed_deg_s(byte) == pytest.approx(deg_s), why


@pytest.mark.parametrize(
    ("byte", "deg_s", "why"),
    [(0x00, 0.5, "slowest tilt"), (0x3F, 60.0, "fastest tilt")],
)
def test_tilt_speed_curve(byte: int, deg_s: float, why: str) -> None:
    assert tilt_speed_deg_s(byte) == pytest.approx(deg_s), why


@pytest.mark.parametrize("byte", [-1, 0x41])
def test_pan_speed_outside_range_is_refused(byte: int) -> None:
    with pytest.raises(ValueError, match="0x00-0x40"):
        pan_speed_deg_s(byte)


@given(st.integers(0, 0x3F))
def test_speeds_rise_with_the_byte(byte: int) -> None:
    assert pan_speed_deg_s(byte + 1) > pan_speed_deg_s(byte)
    if byte < 0x3F:
        assert tilt_speed_deg_s(byte + 1) > tilt_speed_deg_s(byte)


@pytest.mark.parametrize(
    ("start", "end", "delta", "why"),
    [
        (10.0, 350.0, -20.0, "across 0 going left is shorter"),
        (350.0, 10.0, 20.0, "across 0 going right"),
        (0.0, 90.0, 90.0, "plain"),
        (0.0, 180.0, 180.0, "a half turn goes right"),
    ],
)
def test_pan_delta_takes_the_shorter_way(start: float, end: float, delta: float, why: str) -> None:
    assert pan_delta(start, end) == pytest.approx(delta), why


@given(st.floats(-1e6, 1e6, allow_nan=False))
def test_wrap_pan_stays_in_half_open_turn(degrees: float) -> None:
    assert 0.0 <= wrap_pan(degrees) < 360.0


@pytest.mark.parametrize(
    ("value", "lo", "hi", "count", "why"),
    [
        (-90.0, -90.0, 30.0, 0, "lower stop"),
        (30.0, -90.0, 30.0, 1023, "upper stop"),
        (0.0, -90.0, 30.0, 767, "horizon: 90/120 of 1023 = 767.25"),
        (90.0, 0.0, 360.0, 256, "a quarter turn: 255.75"),
        (-100.0, -90.0, 30.0, 0, "beyond a stop clamps"),
    ],
)
def test_to_count(value: float, lo: float, hi: float, count: int, why: str) -> None:
    assert to_count(value, lo, hi) == count, why


def test_drive_stops_tilt_at_its_end_stop_but_pan_wraps() -> None:
    drive = Drive(pan_rate=100.0, tilt_rate=60.0)
    progress = drive.at(Pose(), 4.0)
    assert progress.pose.pan == pytest.approx(40.0)  # 400 deg wraps
    assert progress.pose.tilt == 30.0
    assert progress.moving  # pan never reaches a stop


def test_drive_at_end_stops_is_not_moving() -> None:
    progress = Drive(tilt_rate=-60.0, zoom_rate=1.0).at(Pose(), 10.0)
    assert (progress.pose.tilt, progress.pose.zoom) == (-90.0, 1.0)
    assert not progress.moving


@pytest.mark.parametrize(
    ("end", "seconds", "why"),
    [
        (Pose(pan=100.0), 1.0, "pan at 100 deg/s"),
        (Pose(pan=300.0), 0.6, "pan the short way: 60 deg"),
        (Pose(tilt=-60.0), 1.0, "tilt at 60 deg/s"),
        (Pose(zoom=1.0), 2.5, "zoom full travel at lens speed 3"),
        (Pose(focus=0.0), 2.5, "focus half travel of a 5 s range"),
        (Pose(pan=50.0, tilt=-60.0), 1.0, "slowest axis sets the time"),
        (Pose(iris=0.0), 0.0, "iris is not part of a preset move"),
    ],
)
def test_transit_time(end: Pose, seconds: float, why: str) -> None:
    assert transit_time(Pose(), end, lens_speed=3) == pytest.approx(seconds), why


def test_transit_moves_all_axes_together_and_keeps_iris() -> None:
    transit = Transit(1, Pose(pan=100.0, tilt=-60.0, iris=0.1), duration=1.0)
    half = transit.at(Pose(iris=0.9), 0.5)
    assert (half.pose.pan, half.pose.tilt, half.pose.iris) == pytest.approx((50.0, -30.0, 0.9))
    assert half.moving and half.preset == 1
    done = transit.at(Pose(iris=0.9), 3.0)
    assert (done.pose.pan, done.pose.iris, done.moving) == (100.0, 0.9, False)


def test_tour_cycles_with_dwell() -> None:
    # Head at pan 100; stops at pan 0 (preset 1) and pan 100 (preset 2), 5 s dwell.
    # Legs are 1 s each: first leg 0-1, dwell 1-6, leg 6-7, dwell 7-12, leg 12-13.
    tour = Tour(1, ((1, Pose(pan=0.0)), (2, Pose(pan=100.0))), dwell=5.0, lens_speed=3)
    origin = Pose(pan=100.0)
    expected = [
        (0.5, 50.0, True, 1),
        (3.0, 0.0, False, 1),
        (6.5, 50.0, True, 2),
        (8.0, 100.0, False, 2),
        (12.5, 50.0, True, 1),
        (14.0, 0.0, False, 1),
        (6.5 + 12.0 * 10, 50.0, True, 2),  # ten periods of 12 s later, same phase
    ]
    for elapsed, pan, moving, preset in expected:
        progress = tour.at(origin, elapsed)
        assert progress.pose.pan == pytest.approx(pan), elapsed
        assert (progress.moving, progress.preset) == (moving, preset), elapsed


def test_tour_of_one_preset_goes_there_and_stays() -> None:
    tour = Tour(2, ((17, Pose(pan=30.0)),), dwell=5.0, lens_speed=3)
    assert tour.at(Pose(), 0.15).pose.pan == pytest.approx(15.0)
    late = tour.at(Pose(), 1000.0)
    assert (late.pose.pan, late.moving, late.preset) == (30.0, False, 17)
