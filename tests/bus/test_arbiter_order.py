"""Which frame goes next: lanes, preemption, EDF, coalescing, relay order, stop repeats."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from datetime import UTC, datetime, timedelta

import pytest

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import BusEvent, DroppedFrame, DropReason, SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.ticket import TicketState
from scheduler.protocol import AuxOff, AuxOn, GotoPreset, Move, Pan, Stop, Tilt, ZoomLensSpeed
from scheduler.testing import FakeClock

from .conftest import FakeLine, drive

FT = 80 / 9600


def test_a_stop_under_saturation_goes_right_after_the_frame_in_flight(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus(capacity=256)
    t0 = clock.monotonic()
    for i in range(200):
        bus.submit(1 + i % 96, ZoomLensSpeed(i % 4), coalesce=False)
    drive(bus, clock, t0 + 10.5 * FT)  # mid-way through the eleventh frame
    stop_at = clock.monotonic()
    ticket = bus.submit(42, Stop(), lane=Lane.SAFETY)
    drive(bus, clock, t0 + 20 * FT)
    commands = line.commands()
    assert commands[11] == (42, Stop())
    assert ticket.sent_at[0] - stop_at == pytest.approx(0.5 * FT)


@pytest.mark.parametrize(
    ("first", "second", "why"),
    [
        (Lane.BACKGROUND, Lane.SCHEDULED, "scheduled before background"),
        (Lane.SCHEDULED, Lane.MANUAL, "manual before scheduled"),
        (Lane.MANUAL, Lane.SAFETY, "safety before manual"),
    ],
)
def test_more_urgent_lane_goes_first(
    *,
    make_bus: Callable[..., BusArbiter],
    line: FakeLine,
    clock: FakeClock,
    first: Lane,
    second: Lane,
    why: str,
) -> None:
    bus = make_bus()
    bus.submit(1, GotoPreset(1), lane=first)  # submitted first ...
    bus.submit(2, GotoPreset(2), lane=second)  # ... but overtaken
    drive(bus, clock, clock.monotonic() + 0.1)
    assert [address for address, _ in line.commands()] == [2, 1], why


def test_a_burst_of_manual_frames_lets_a_due_tour_frame_in_after_one_slot(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    # Four alarms firing at once must not hold a tour frame back for the whole burst.
    bus = make_bus()
    t0 = clock.monotonic()
    tour = bus.submit(60, GotoPreset(1), not_before=t0)
    for address in (50, 51, 52, 53):
        bus.submit(address, GotoPreset(9), lane=Lane.MANUAL)
    drive(bus, clock, t0 + 0.1)
    assert [address for address, _ in line.commands()] == [50, 60, 51, 52, 53]
    assert tour.sent_at[0] - t0 == pytest.approx(FT)  # one slot late, not four


def test_a_manual_frame_that_comes_on_its_own_still_goes_first(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    # An alarm's goto passes a due tour frame over; a second alarm's goto submitted
    # after that was no part of the burst, and keeps its priority.
    bus = make_bus()
    t0 = clock.monotonic()
    tour = bus.submit(60, GotoPreset(1), not_before=t0)
    bus.submit(50, GotoPreset(9), lane=Lane.MANUAL)
    drive(bus, clock, t0 + 0.5 * FT)
    second = bus.submit(51, GotoPreset(9), lane=Lane.MANUAL)
    drive(bus, clock, t0 + 0.1)
    assert [address for address, _ in line.commands()] == [50, 51, 60]
    assert second.sent_at[0] - t0 == pytest.approx(FT)
    assert tour.sent_at[0] - t0 == pytest.approx(2 * FT)


def test_manual_frames_go_back_to_back_while_no_tour_frame_is_due(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    t0 = clock.monotonic()
    bus.submit(60, GotoPreset(1), not_before=t0 + 10 * FT)
    for address in (50, 51, 52):
        bus.submit(address, GotoPreset(9), lane=Lane.MANUAL)
    drive(bus, clock, t0 + 0.2)
    assert [address for address, _ in line.commands()] == [50, 51, 52, 60]


def test_stops_are_never_held_back_for_a_due_tour_frame(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus(redundancy={"stop": 1})
    t0 = clock.monotonic()
    bus.submit(60, GotoPreset(1), not_before=t0)
    for address in (50, 51, 52):
        bus.submit(address, Stop(), lane=Lane.SAFETY)
    drive(bus, clock, t0 + 0.1)
    assert [address for address, _ in line.commands()] == [50, 51, 52, 60]


def test_earliest_deadline_first_within_a_lane(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    t0 = clock.monotonic()
    bus.submit(1, GotoPreset(1), latest=t0 + 5.0)
    bus.submit(2, GotoPreset(1), latest=t0 + 1.0)
    bus.submit(3, GotoPreset(1), latest=t0 + 3.0)
    bus.submit(4, GotoPreset(1))  # no deadline: due now, so most urgent
    drive(bus, clock, t0 + 0.1)
    assert [address for address, _ in line.commands()] == [4, 2, 3, 1]


def test_equal_deadlines_keep_submission_order(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    t0 = clock.monotonic()
    for address in (5, 3, 9, 1):
        bus.submit(address, GotoPreset(1), not_before=t0)
    drive(bus, clock, t0 + 0.1)
    assert [address for address, _ in line.commands()] == [5, 3, 9, 1]


def test_a_future_urgent_frame_does_not_hold_the_line_idle(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    t0 = clock.monotonic()
    bus.submit(1, GotoPreset(1), lane=Lane.SAFETY, not_before=t0 + 0.5)
    bus.submit(2, GotoPreset(1), lane=Lane.BACKGROUND)
    drive(bus, clock, t0 + 1.0)
    assert [(round(at - t0, 6), f.address) for at, f in line.frames()] == [(0.0, 2), (0.5, 1)]


# -- coalescing ---------------------------------------------------------------------


def test_newer_goto_replaces_a_queued_older_one(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    bus.submit(9, GotoPreset(1))
    bus.pump()  # that one is on the wire; the rest queue behind it
    old = bus.submit(1, GotoPreset(3))
    new = bus.submit(1, GotoPreset(5))
    drive(bus, clock, clock.monotonic() + 0.1)
    assert line.commands() == [(9, GotoPreset(1)), (1, GotoPreset(5))]
    assert old.state is TicketState.DROPPED
    assert old.reason is DropReason.SUPERSEDED
    assert new.state is TicketState.SENT


def test_newer_movement_replaces_older_movement_of_the_same_address(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    bus.submit(9, GotoPreset(1))
    bus.pump()
    bus.submit(1, Move(pan=Pan.LEFT), lane=Lane.MANUAL)
    bus.submit(2, Move(tilt=Tilt.UP), lane=Lane.MANUAL)
    bus.submit(1, Move(pan=Pan.RIGHT), lane=Lane.MANUAL)
    drive(bus, clock, clock.monotonic() + 0.1)
    assert line.commands() == [
        (9, GotoPreset(1)),
        (2, Move(tilt=Tilt.UP)),  # the replacement took the newer one's place
        (1, Move(pan=Pan.RIGHT)),
    ]


# (first, second, second lane, second not-before offset, expected sent, why)
NOT_MERGED = [
    (GotoPreset(3), Move(pan=Pan.LEFT), Lane.SCHEDULED, 0.0, 2, "goto and move are two groups"),
    (GotoPreset(3), GotoPreset(5), Lane.MANUAL, 0.0, 2, "different lanes are never merged"),
    (GotoPreset(3), GotoPreset(5), Lane.SCHEDULED, 5.0, 2, "a later-booked step is a step"),
    (AuxOn(3), AuxOn(3), Lane.SCHEDULED, 0.0, 2, "aux frames are never merged"),
    (AuxOn(3), AuxOff(3), Lane.SCHEDULED, 0.0, 2, "an aux pair is never merged"),
    (ZoomLensSpeed(1), ZoomLensSpeed(2), Lane.SCHEDULED, 0.0, 2, "only goto and movement merge"),
]


@pytest.mark.parametrize(("first", "second", "lane", "offset", "sent", "why"), NOT_MERGED)
def test_what_is_not_merged(
    *,
    make_bus: Callable[..., BusArbiter],
    line: FakeLine,
    clock: FakeClock,
    first: object,
    second: object,
    lane: Lane,
    offset: float,
    sent: int,
    why: str,
) -> None:
    bus = make_bus()
    t0 = clock.monotonic()
    bus.submit(9, GotoPreset(1))
    bus.pump()
    bus.submit(1, first, lane=Lane.SCHEDULED)  # type: ignore[arg-type]
    bus.submit(1, second, lane=lane, not_before=t0 + offset)  # type: ignore[arg-type]
    drive(bus, clock, t0 + 6.0)
    assert len([a for a, _ in line.commands() if a == 1]) == sent, why


def test_coalesce_false_keeps_both(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    bus.submit(9, GotoPreset(1))
    bus.pump()
    bus.submit(1, GotoPreset(3), coalesce=False)
    bus.submit(1, GotoPreset(5), coalesce=False)
    drive(bus, clock, clock.monotonic() + 0.1)
    assert line.commands()[1:] == [(1, GotoPreset(3)), (1, GotoPreset(5))]


def test_aux_pair_keeps_its_order_even_when_the_off_is_more_urgent(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    for i in range(5):
        bus.submit(10 + i, GotoPreset(1), lane=Lane.SCHEDULED, coalesce=False)
    bus.pump()  # the first of them is on the wire
    bus.submit(3, AuxOn(3), lane=Lane.BACKGROUND)  # wash on, queued behind everything
    bus.submit(3, AuxOff(3), lane=Lane.SAFETY)  # the watchdog's OFF
    drive(bus, clock, clock.monotonic() + 1.0)
    aux = [(i, c) for i, (a, c) in enumerate(line.commands()) if a == 3]
    # Never OFF before ON (the relay would stay on); and the OFF is not held behind the
    # background lane either: the ON it must follow is lifted to the safety lane.
    assert [c for _, c in aux] == [AuxOn(3), AuxOff(3)]
    assert [i for i, _ in aux] == [1, 2]


def test_aux_of_other_relays_are_independent(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    bus.submit(9, GotoPreset(1))
    bus.pump()
    bus.submit(3, AuxOn(1), lane=Lane.BACKGROUND)
    bus.submit(3, AuxOff(2), lane=Lane.SAFETY)
    drive(bus, clock, clock.monotonic() + 1.0)
    assert line.commands()[1:] == [(3, AuxOff(2)), (3, AuxOn(1))]


# -- stop redundancy -----------------------------------------------------------------


def test_stop_is_sent_twice_100_ms_apart_without_delaying_others(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    t0 = clock.monotonic()
    ticket = bus.submit(4, Stop(), lane=Lane.SAFETY)
    for i in range(20):
        bus.submit(10 + i, ZoomLensSpeed(i % 4), coalesce=False)
    drive(bus, clock, t0 + 0.05)
    assert not ticket.done  # the repeat is still to go
    drive(bus, clock, t0 + 1.0)
    stops = [at - t0 for at, f in line.frames() if f.address == 4]
    # 0.1 s is exactly 12 frame times at 9600 8N1: the repeat takes that slot.
    assert stops == pytest.approx([0.0, 0.1], abs=1e-9)
    assert len(line.writes) == 22
    starts = line.starts()
    assert [b - a for a, b in itertools.pairwise(starts)] == pytest.approx([FT] * 21)
    assert ticket.state is TicketState.SENT
    assert len(ticket.sent_at) == 2


def test_redundancy_is_configurable_per_kind(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus(redundancy={"stop": 3, "aux-off": 2}, repeat_gap=0.05)
    t0 = clock.monotonic()
    bus.submit(4, Stop(), lane=Lane.SAFETY)
    bus.submit(5, AuxOff(3), lane=Lane.SAFETY)
    bus.submit(6, GotoPreset(1))
    drive(bus, clock, t0 + 1.0)
    counts = {a: sum(1 for x, _ in line.commands() if x == a) for a in (4, 5, 6)}
    assert counts == {4: 3, 5: 2, 6: 1}


def test_copies_overrides_redundancy(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    bus.submit(4, Stop(), lane=Lane.SAFETY, copies=1)
    drive(bus, clock, clock.monotonic() + 1.0)
    assert line.commands() == [(4, Stop())]


def test_repeat_of_a_stop_is_withdrawn_by_a_newer_move(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock, events: list[BusEvent]
) -> None:
    bus = make_bus()
    bus.add_listener(events.append)
    t0 = clock.monotonic()
    stop = bus.submit(4, Stop(), lane=Lane.SAFETY)
    drive(bus, clock, t0 + 0.03)
    bus.submit(4, Move(pan=Pan.LEFT), lane=Lane.MANUAL)
    drive(bus, clock, t0 + 1.0)
    # Re-sending the old stop would halt the move the operator has just started.
    assert line.commands() == [(4, Stop()), (4, Move(pan=Pan.LEFT))]
    assert stop.state is TicketState.SENT
    withdrawn = [e for e in events if isinstance(e, DroppedFrame)]
    assert [(e.reason, e.copy) for e in withdrawn] == [(DropReason.WITHDRAWN, 2)]


def test_sent_frame_events_describe_each_copy(
    make_bus: Callable[..., BusArbiter], clock: FakeClock, events: list[BusEvent]
) -> None:
    bus = make_bus()
    bus.add_listener(events.append)
    t0 = clock.monotonic()
    bus.submit(4, Stop(), lane=Lane.SAFETY, tag="tour:7")
    drive(bus, clock, t0 + 1.0)
    sent = [e for e in events if isinstance(e, SentFrame)]
    assert [(e.address, e.command, e.lane, e.tag, e.copy) for e in sent] == [
        (4, Stop(), Lane.SAFETY, "tour:7", 1),
        (4, Stop(), Lane.SAFETY, "tour:7", 2),
    ]
    assert sent[0].frame.hex() == "B0 03 00 00 00 00 BF 0C"
    assert sent[1].lateness == pytest.approx(0.0)  # the repeat left on its own time
    assert sent[0].wall == datetime(2026, 1, 1, tzinfo=UTC)  # the fake clock's start
    assert sent[1].wall == datetime(2026, 1, 1, tzinfo=UTC) + timedelta(seconds=0.1)
