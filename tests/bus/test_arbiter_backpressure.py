"""The bounded queue: per-lane capacity, blocking submit, QueueFullError."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import pytest

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.lanes import Lane
from scheduler.bus.ticket import Ticket, TicketState
from scheduler.errors import BusError, QueueFullError
from scheduler.protocol import GotoPreset, Stop, ZoomLensSpeed
from scheduler.testing import FakeClock

from .conftest import FakeLine, drive


def wait_for(condition: Callable[[], bool], limit: float = 5.0) -> None:
    """Wait (really, but only as long as it takes) for another thread to get somewhere."""
    deadline = time.monotonic() + limit
    while not condition():
        assert time.monotonic() < deadline, "the other thread never got there"
        time.sleep(0.001)


def fill(bus: BusArbiter, lane: Lane, count: int) -> None:
    for i in range(count):
        bus.submit(1 + i % 96, ZoomLensSpeed(i % 4), lane=lane, coalesce=False, block=False)


def test_full_lane_refuses_at_once_without_blocking(make_bus: Callable[..., BusArbiter]) -> None:
    bus = make_bus(capacity=3)
    fill(bus, Lane.SCHEDULED, 3)
    with pytest.raises(QueueFullError, match=r"queue of lane scheduled on .* is full \(3 frames\)"):
        bus.submit(9, ZoomLensSpeed(1), block=False)
    assert bus.stats().queue_depth[Lane.SCHEDULED] == 3


def test_full_lane_times_out_on_the_clock(autojump_clock: FakeClock) -> None:
    line = FakeLine(autojump_clock)
    bus = BusArbiter(line, clock=autojump_clock, name="fake://timeout", capacity=1)
    try:
        bus.open()
        bus.submit(1, ZoomLensSpeed(1))
        t0 = autojump_clock.monotonic()
        with pytest.raises(QueueFullError):
            bus.submit(2, ZoomLensSpeed(1), timeout=2.5)
        assert autojump_clock.monotonic() - t0 == pytest.approx(2.5)
    finally:
        bus.close(drain=False)


def test_other_lanes_are_not_blocked_by_a_full_one(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus(capacity=4)
    fill(bus, Lane.BACKGROUND, 4)
    stop = bus.submit(7, Stop(), lane=Lane.SAFETY, block=False)
    assert bus.stats().queue_depth[Lane.BACKGROUND] == 4, "admitted while background is full"
    # Short of the stop's repeat, a repeat gap (100 ms) after it.
    drive(bus, clock, clock.monotonic() + 0.05)
    assert stop.sent_at is not None  # its first copy; the ticket waits for the repeat
    sent = line.commands()
    # First on the wire, the background flood notwithstanding; the flood follows.
    assert sent[0] == (7, Stop())
    assert [address for address, _ in sent[1:]] == [1, 2, 3, 4]


def test_replacing_submission_is_admitted_when_full(make_bus: Callable[..., BusArbiter]) -> None:
    bus = make_bus(capacity=2)
    old = bus.submit(1, GotoPreset(3), block=False)
    bus.submit(2, GotoPreset(3), block=False)
    new = bus.submit(1, GotoPreset(5), block=False)  # takes the old one's place
    assert old.state is TicketState.DROPPED
    assert not new.done
    assert bus.stats().queue_depth[Lane.SCHEDULED] == 2


def test_blocked_submit_resumes_when_a_frame_leaves(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus(capacity=2)
    fill(bus, Lane.SCHEDULED, 2)
    result: list[Ticket] = []
    submitter = threading.Thread(target=lambda: result.append(bus.submit(50, GotoPreset(1))))
    submitter.start()
    wait_for(lambda: bool(bus._waiters))  # it is waiting for room
    assert not result
    bus.pump()  # one frame leaves
    submitter.join(5)
    assert not submitter.is_alive()
    drive(bus, clock, clock.monotonic() + 0.1)
    assert result[0].state is TicketState.SENT
    assert [a for a, _ in line.commands()] == [1, 2, 50]


def test_capacity_must_be_positive(make_bus: Callable[..., BusArbiter]) -> None:
    with pytest.raises(BusError, match="queue capacity must be at least 1 per lane, got 0"):
        make_bus(capacity=0)
