"""One simulated receiver on a fake timeline.

Times are plain monotonic seconds (the receiver takes the arrival time with each
command). Expected positions come from the documented model by hand: pan 0x40 =
100 deg/s, tilt 0x3F = 60 deg/s, tilt stops -90/+30, zoom full travel 2.5 s at lens
speed 3 and 10 s at 0, focus 5 s, iris 3 s, autopan 10 deg/s right.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scheduler.protocol import (
    Autopan,
    AuxOff,
    AuxOn,
    Command,
    DisplayMenu,
    ErasePreset,
    Focus,
    GotoPreset,
    Iris,
    Move,
    Pan,
    PositionReport,
    ReportPosition,
    RunPatrol,
    SavePreset,
    Stop,
    Tilt,
    Tx1500Key,
    UnknownAdditional,
    Zoom,
    ZoomLensSpeed,
)
from scheduler.sim.head import Pose
from scheduler.sim.receiver import Receiver

T0 = 1000.0
RIGHT_FAST = Move(pan=Pan.RIGHT, pan_speed=0x40)
LEFT_FAST = Move(pan=Pan.LEFT, pan_speed=0x40)
UP_FAST = Move(tilt=Tilt.UP, tilt_speed=0x3F)
DOWN_FAST = Move(tilt=Tilt.DOWN, tilt_speed=0x3F)


def run(receiver: Receiver, *steps: tuple[float, Command]) -> None:
    for offset, command in steps:
        receiver.handle(command, T0 + offset)


@pytest.mark.parametrize(
    ("command", "after", "pan", "tilt", "why"),
    [
        (RIGHT_FAST, 2.0, 200.0, 0.0, "pan right 100 deg/s"),
        (RIGHT_FAST, 4.0, 40.0, 0.0, "pan is continuous: 400 deg wraps to 40"),
        (LEFT_FAST, 1.0, 260.0, 0.0, "pan left decreases the angle, across 0"),
        (Move(pan=Pan.RIGHT, pan_speed=0x00), 10.0, 5.0, 0.0, "slowest pan 0.5 deg/s"),
        (UP_FAST, 0.25, 0.0, 15.0, "tilt up 60 deg/s"),
        (UP_FAST, 5.0, 0.0, 30.0, "tilt stops at the upper stop +30"),
        (DOWN_FAST, 1.0, 0.0, -60.0, "tilt down"),
        (DOWN_FAST, 9.0, 0.0, -90.0, "tilt stops at the lower stop -90"),
        (
            Move(pan=Pan.RIGHT, tilt=Tilt.DOWN, pan_speed=0x40, tilt_speed=0x3F),
            0.5,
            50.0,
            -30.0,
            "diagonal moves both axes",
        ),
    ],
)
def test_manual_movement_speeds(
    command: Move, after: float, pan: float, tilt: float, why: str
) -> None:
    receiver = Receiver(1)
    run(receiver, (0.0, command))
    state = receiver.state_at(T0 + after)
    assert (state.pan, state.tilt) == pytest.approx((pan, tilt)), why
    assert state.mode == "manual"


def test_movement_is_latched_until_stop() -> None:
    receiver = Receiver(1)
    run(receiver, (0.0, RIGHT_FAST))
    assert receiver.state_at(T0 + 10.0).pan == pytest.approx(280.0)  # 1000 deg later
    run(receiver, (10.5, Stop()))
    stopped = receiver.state_at(T0 + 60.0)
    assert stopped.pan == pytest.approx(330.0)
    assert (stopped.mode, stopped.moving) == ("still", False)


def test_a_new_manual_frame_replaces_the_old_one() -> None:
    receiver = Receiver(1)
    run(receiver, (0.0, RIGHT_FAST), (1.0, UP_FAST))
    state = receiver.state_at(T0 + 1.25)
    assert (state.pan, state.tilt) == pytest.approx((100.0, 15.0))
    assert state.manual == UP_FAST


def test_tilt_held_at_its_stop_is_latched_but_not_moving() -> None:
    receiver = Receiver(1)
    run(receiver, (0.0, UP_FAST))
    assert receiver.state_at(T0 + 0.1).moving
    at_stop = receiver.state_at(T0 + 1.0)
    assert (at_stop.mode, at_stop.moving, at_stop.tilt) == ("manual", False, 30.0)


@pytest.mark.parametrize(
    ("command", "after", "axis", "value", "why"),
    [
        (Move(zoom=Zoom.IN), 1.0, "zoom", 0.4, "2.5 s full travel at lens speed 3"),
        (Move(zoom=Zoom.IN), 5.0, "zoom", 1.0, "zoom stops at tele"),
        (Move(zoom=Zoom.OUT), 1.0, "zoom", 0.0, "already wide: stays"),
        (Move(focus=Focus.NEAR), 1.0, "focus", 0.3, "5 s full travel, from 0.5"),
        (Move(focus=Focus.FAR), 1.0, "focus", 0.7, "far increases"),
        (Move(iris=Iris.OPEN), 1.0, "iris", 0.5 + 1 / 3, "3 s full travel"),
        (Move(iris=Iris.CLOSE), 2.0, "iris", 0.0, "closes to its stop"),
    ],
)
def test_lens_axes_move_while_commanded(
    command: Move, after: float, axis: str, value: float, why: str
) -> None:
    receiver = Receiver(1)
    run(receiver, (0.0, command))
    assert getattr(receiver.state_at(T0 + after), axis) == pytest.approx(value), why


def test_zoom_lens_speed_applies_to_a_zoom_in_progress() -> None:
    receiver = Receiver(1)
    run(receiver, (0.0, Move(zoom=Zoom.IN)), (1.0, ZoomLensSpeed(0)))
    state = receiver.state_at(T0 + 2.0)
    assert state.zoom == pytest.approx(0.4 + 0.1)  # then 10 s full travel
    assert state.zoom_lens_speed == 0


def test_presets_save_and_go_to_with_transit() -> None:
    receiver = Receiver(1)
    run(receiver, (0.0, RIGHT_FAST), (1.0, Stop()), (1.0, SavePreset(1)))
    run(receiver, (2.0, LEFT_FAST), (3.0, Stop()))  # back to pan 0
    run(receiver, (4.0, GotoPreset(1)))
    half = receiver.state_at(T0 + 4.5)
    assert half.pan == pytest.approx(50.0)
    assert (half.mode, half.moving, half.preset) == ("goto", True, 1)
    assert half.arrives_at == pytest.approx(T0 + 5.0)
    there = receiver.state_at(T0 + 5.0)
    assert (there.pan, there.moving) == (pytest.approx(100.0), False)


def test_go_to_takes_the_shorter_way_round() -> None:
    receiver = Receiver(1, home=Pose(pan=350.0))
    run(receiver, (0.0, SavePreset(2)), (0.0, RIGHT_FAST), (0.2, Stop()))  # now at 10
    run(receiver, (1.0, GotoPreset(2)))
    assert receiver.state_at(T0 + 1.1).pan == pytest.approx(0.0, abs=1e-9)
    assert receiver.state_at(T0 + 1.2).pan == pytest.approx(350.0)


def test_save_during_a_move_stores_where_the_head_is_then() -> None:
    receiver = Receiver(1)
    run(receiver, (0.0, RIGHT_FAST), (0.3, SavePreset(4)))
    assert receiver.state_at(T0 + 0.3).presets[4].pan == pytest.approx(30.0)
    assert receiver.state_at(T0 + 1.0).pan == pytest.approx(100.0), "save does not stop"


def test_go_to_of_a_preset_never_saved_is_ignored_and_recorded() -> None:
    receiver = Receiver(7)
    run(receiver, (0.0, RIGHT_FAST))
    effect = receiver.handle(GotoPreset(5), T0 + 1.0)
    assert effect.ignored
    state = receiver.state_at(T0 + 2.0)
    assert state.pan == pytest.approx(200.0), "the movement carries on"
    assert [(i.at, i.command) for i in state.ignored] == [(T0 + 1.0, GotoPreset(5))]
    assert "never saved" in state.ignored[0].reason


def test_erase_forgets_a_preset() -> None:
    receiver = Receiver(1)
    run(receiver, (0.0, SavePreset(3)), (1.0, ErasePreset(3)))
    assert 3 not in receiver.state_at(T0 + 1.0).presets
    assert receiver.handle(GotoPreset(3), T0 + 2.0).ignored
    assert receiver.handle(ErasePreset(9), T0 + 3.0).ignored, "erasing nothing is recorded"


def test_stop_halts_a_go_to_in_transit() -> None:
    receiver = Receiver(1)
    run(receiver, (0.0, RIGHT_FAST), (1.0, Stop()), (1.0, SavePreset(1)))
    run(receiver, (1.0, LEFT_FAST), (2.0, Stop()), (3.0, GotoPreset(1)), (3.25, Stop()))
    state = receiver.state_at(T0 + 10.0)
    assert state.pan == pytest.approx(25.0)
    assert state.mode == "still"


def test_relays_remember_since_when_they_are_on() -> None:
    receiver = Receiver(1)
    run(receiver, (5.0, AuxOn(3)), (7.0, AuxOn(3)), (7.0, AuxOn(8)))
    state = receiver.state_at(T0 + 8.0)
    assert dict(state.relays_on) == {3: T0 + 5.0, 8: T0 + 7.0}, "a repeated ON keeps its time"
    run(receiver, (9.0, AuxOff(3)), (9.0, AuxOff(2)))
    state = receiver.state_at(T0 + 9.0)
    assert dict(state.relays_on) == {8: T0 + 7.0}
    assert state.relay_on(8) and not state.relay_on(3)


def test_autopan_pans_until_another_motion_command() -> None:
    receiver = Receiver(1)
    run(receiver, (0.0, Autopan()))
    state = receiver.state_at(T0 + 3.0)
    assert (state.mode, state.pan, state.moving) == ("autopan", pytest.approx(30.0), True)
    assert receiver.state_at(T0 + 40.0).pan == pytest.approx(40.0), "400 deg: continuous"
    run(receiver, (41.0, Stop()))
    assert receiver.state_at(T0 + 50.0).pan == pytest.approx(50.0)
    run(receiver, (60.0, Autopan()), (61.0, UP_FAST))
    after = receiver.state_at(T0 + 62.0)
    assert (after.mode, after.pan) == ("manual", pytest.approx(60.0))


def _with_presets(*pans: tuple[int, float]) -> Receiver:
    """A receiver with presets saved at the given ascending pans (by panning right
    at 100 deg/s and saving), then panned back to 0 and still, all before T0."""
    receiver = Receiver(1)
    t, pan_now = T0 - 100.0, 0.0
    for number, pan in pans:
        receiver.handle(RIGHT_FAST, t)
        t += (pan - pan_now) / 100.0
        pan_now = pan
        receiver.handle(Stop(), t)
        receiver.handle(SavePreset(number), t)
    receiver.handle(LEFT_FAST, t)
    receiver.handle(Stop(), t + pan_now / 100.0)
    assert receiver.state_at(T0).pan == pytest.approx(0.0, abs=1e-9)
    return receiver


def test_patrol_1_cycles_through_presets_1_to_16_with_dwell() -> None:
    receiver = _with_presets((1, 100.0), (2, 200.0), (20, 300.0))
    run(receiver, (0.0, RunPatrol(1)))
    # From pan 0: leg to 100 (0-1 s), dwell (1-6), leg to 200 (6-7), dwell (7-12),
    # leg back to 100 (12-13); preset 20 belongs to patrol 2.
    for offset, pan, moving, preset in [
        (0.5, 50.0, True, 1),
        (3.0, 100.0, False, 1),
        (6.5, 150.0, True, 2),
        (10.0, 200.0, False, 2),
        (12.5, 150.0, True, 1),
        (15.0, 100.0, False, 1),
    ]:
        state = receiver.state_at(T0 + offset)
        assert (state.mode, state.patrol) == ("patrol", 1)
        assert state.pan == pytest.approx(pan), offset
        assert (state.moving, state.preset) == (moving, preset), offset


def test_patrol_2_uses_presets_17_to_32() -> None:
    receiver = _with_presets((1, 30.0), (20, 100.0))
    run(receiver, (0.0, RunPatrol(2)))
    state = receiver.state_at(T0 + 100.0)
    assert (state.patrol, state.preset, state.pan) == (2, 20, pytest.approx(100.0))


def test_patrol_ends_on_stop() -> None:
    receiver = _with_presets((1, 100.0))
    run(receiver, (0.0, RunPatrol(1)), (0.5, Stop()))
    state = receiver.state_at(T0 + 5.0)
    assert (state.mode, state.pan, state.patrol) == ("still", pytest.approx(50.0), None)


def test_patrol_without_presets_in_its_range_is_ignored() -> None:
    receiver = _with_presets((20, 30.0))
    run(receiver, (0.0, RIGHT_FAST))
    assert receiver.handle(RunPatrol(1), T0 + 1.0).ignored
    assert receiver.state_at(T0 + 1.0).mode == "manual"


def test_menu_tx1500_and_unknown_commands_are_recorded() -> None:
    receiver = Receiver(1)
    run(receiver, (1.0, DisplayMenu()), (2.0, Tx1500Key(2)), (3.0, Tx1500Key(4)))
    unknown = UnknownAdditional(0, 0x11, 0, 0)
    assert receiver.handle(unknown, T0 + 4.0).ignored
    state = receiver.state_at(T0 + 5.0)
    assert state.menu_shown
    assert state.tx1500_keys == ((T0 + 2.0, 2), (T0 + 3.0, 4))
    assert [i.command for i in state.ignored] == [unknown]


@pytest.mark.parametrize(
    ("address", "home", "hex_bytes", "why"),
    [
        (
            1,
            Pose(),
            "B0 00 00 00 05 7F 00 00 04 00 BF 71",
            "home: pan 0, tilt 0 = 767 of -90..+30, zoom 0, focus 0.5 = 512",
        ),
        (
            3,
            Pose(pan=90.0, tilt=30.0, zoom=1.0, focus=0.0),
            "B0 02 02 00 07 7F 07 7F 00 00 BF 0F",
            "pan 90 = 256, tilt at upper stop = 1023, zoom tele = 1023, focus near = 0",
        ),
    ],
)
def test_report_position_answers_the_12_byte_report(
    address: int, home: Pose, hex_bytes: str, why: str
) -> None:
    effect = Receiver(address, home=home).handle(ReportPosition(), T0)
    assert effect.report is not None
    assert effect.report.to_bytes() == bytes.fromhex(hex_bytes), why


def test_report_position_follows_movement() -> None:
    receiver = Receiver(2)
    run(receiver, (0.0, RIGHT_FAST))
    report = receiver.handle(ReportPosition(), T0 + 0.9).report
    assert report == PositionReport(2, pan=256, tilt=767, zoom=0, focus=512)  # 90 deg


def test_time_going_backwards_is_a_bug_not_ignored() -> None:
    receiver = Receiver(1)
    run(receiver, (5.0, Stop()))
    with pytest.raises(ValueError, match="time went back"):
        receiver.handle(Stop(), T0 + 4.0)


_commands = st.one_of(
    st.builds(
        Move,
        pan=st.sampled_from([None, Pan.LEFT, Pan.RIGHT]),
        tilt=st.sampled_from([Tilt.UP, Tilt.DOWN]),
        zoom=st.sampled_from([None, Zoom.IN, Zoom.OUT]),
        pan_speed=st.integers(0, 0x40),
        tilt_speed=st.integers(0, 0x3F),
    ),
    st.just(Stop()),
    st.just(Autopan()),
    st.builds(SavePreset, st.integers(1, 32)),
    st.builds(GotoPreset, st.integers(1, 32)),
    st.builds(RunPatrol, st.integers(1, 2)),
    st.builds(ZoomLensSpeed, st.integers(0, 3)),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 30.0), _commands), max_size=12), st.floats(0.0, 100.0))
def test_position_stays_inside_the_stops_and_looking_changes_nothing(
    steps: list[tuple[float, Command]], later: float
) -> None:
    receiver = Receiver(1)
    now = T0
    for gap, command in steps:
        now += gap
        receiver.handle(command, now)
    end = now + later
    first = receiver.state_at(end)
    receiver.state_at(now + later / 2)  # a look in between must not disturb anything
    assert receiver.state_at(end) == first
    assert 0.0 <= first.pan < 360.0
    assert -90.0 <= first.tilt <= 30.0
    assert all(0.0 <= v <= 1.0 for v in (first.zoom, first.focus, first.iris))
    report = receiver.handle(ReportPosition(), end).report
    assert report is not None and all(
        0 <= v <= 1023 for v in (report.pan, report.tilt, report.zoom, report.focus)
    )
