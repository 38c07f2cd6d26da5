"""A vanished port is an event: reported, reopened with capped back-off, resumed."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import pytest

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import BusEvent, DropReason, PortEvent, PortState
from scheduler.bus.lanes import Lane
from scheduler.bus.ticket import TicketState
from scheduler.errors import TransportError
from scheduler.protocol import GotoPreset, Stop, ZoomLensSpeed
from scheduler.testing import FakeClock

from .conftest import FakeLine, drive

FT = 80 / 9600


def port_events(events: list[BusEvent]) -> list[PortEvent]:
    return [e for e in events if isinstance(e, PortEvent)]


def test_loss_is_reported_and_the_frame_goes_after_reopening(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock, events: list[BusEvent]
) -> None:
    bus = make_bus()
    bus.add_listener(events.append)
    t0 = clock.monotonic()
    line.fail_writes = 1  # the adapter is unplugged as the first frame goes
    ticket = bus.submit(3, GotoPreset(4))
    bus.pump()
    assert bus.state is PortState.LOST
    lost = port_events(events)[-1]
    assert lost.state is PortState.LOST
    assert lost.error == "port fake://line lost: input/output error (unplugged?)"
    assert lost.retry_at == pytest.approx(t0 + 0.5)
    drive(bus, clock, t0 + 1.0)
    assert bus.state is PortState.OPEN
    assert line.commands() == [(3, GotoPreset(4))]
    assert ticket.sent_at == pytest.approx([t0 + 0.5])
    stats = bus.stats()
    assert (stats.port_losses, stats.reopen_attempts) == (1, 1)


def test_back_off_doubles_up_to_its_cap(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock, events: list[BusEvent]
) -> None:
    bus = make_bus(retry_initial=0.5, retry_max=4.0)
    bus.add_listener(events.append)
    t0 = clock.monotonic()
    line.fail_writes = 1
    line.refuse = 5  # the port stays away for five attempts
    bus.submit(3, GotoPreset(4))
    drive(bus, clock, t0 + 30.0)
    attempts = [at - t0 for at in line.opens[1:]]  # opens[0] was open() itself
    # 0.5, then +1, +2, +4, +4 (capped), +4: the sixth attempt succeeds.
    assert attempts == pytest.approx([0.5, 1.5, 3.5, 7.5, 11.5, 15.5])
    states = [(e.state, e.attempt) for e in port_events(events)]
    assert states == [
        (PortState.OPEN, 0),  # from open(), delivered at the first step
        (PortState.LOST, 0),
        *[(PortState.LOST, n) for n in range(1, 6)],
        (PortState.OPEN, 6),
    ]
    assert line.commands() == [(3, GotoPreset(4))]


def test_frames_whose_deadline_passed_during_the_loss_are_dropped_the_rest_paced(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus(retry_initial=2.0)
    t0 = clock.monotonic()
    line.fail_writes = 1
    expiring = [
        bus.submit(1 + i, ZoomLensSpeed(1), latest=t0 + 1.0, coalesce=False) for i in range(5)
    ]
    lasting = [bus.submit(10 + i, ZoomLensSpeed(2), coalesce=False) for i in range(20)]
    drive(bus, clock, t0 + 5.0)
    assert all(t.reason is DropReason.LATE for t in expiring)
    assert all(t.state is TicketState.SENT for t in lasting)
    starts = line.starts()
    assert starts[0] == pytest.approx(t0 + 2.0)
    # Two seconds of queue behind a dead port still leave at line pace, not in a burst.
    assert [b - a for a, b in itertools.pairwise(starts)] == pytest.approx([FT] * 19)


def test_port_missing_at_start_can_be_waited_for(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    line.refuse = 2
    bus = make_bus(require_port=False)
    assert bus.state is PortState.LOST
    ticket = bus.submit(1, Stop(), copies=1)
    drive(bus, clock, clock.monotonic() + 5.0)
    assert ticket.state is TicketState.SENT


def test_port_missing_at_start_raises_by_default(line: FakeLine, clock: FakeClock) -> None:
    line.refuse = 1
    bus = BusArbiter(line, clock=clock, name="fake://missing")
    with pytest.raises(TransportError, match="cannot open port fake://line: no such device"):
        bus.open()
    bus.close(drain=False)


def test_submitting_while_lost_queues(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    t0 = clock.monotonic()
    line.fail_writes = 1
    bus.submit(1, GotoPreset(1))
    bus.pump()
    assert bus.state is PortState.LOST
    stop = bus.submit(2, Stop(), lane=Lane.SAFETY, copies=1)
    assert bus.stats().queued == 2
    drive(bus, clock, t0 + 1.0)
    assert stop.state is TicketState.SENT
    assert [a for a, _ in line.commands()] == [2, 1]  # the stop (safety) first


def test_a_frame_is_dropped_at_its_deadline_between_two_failed_reopens(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock, events: list[BusEvent]
) -> None:
    # A manual go-to asked for while the port is away must be answered "dropped" at its
    # deadline, not at the next reopen attempt seconds later (nor sent then).
    bus = make_bus(retry_initial=0.5, retry_max=8.0)
    bus.add_listener(events.append)
    t0 = clock.monotonic()
    line.fail_writes = 1
    line.refuse = 10
    bus.submit(1, Stop(), lane=Lane.SAFETY, copies=1)
    drive(bus, clock, t0 + 3.4)  # failed reopens at 0.5 and 1.5; the next at 3.5
    goto = bus.submit(3, GotoPreset(7), lane=Lane.MANUAL, latest=t0 + 4.6)
    drive(bus, clock, t0 + 4.7)  # the reopen at 3.5 fails too: the next is at 7.5
    assert goto.state is TicketState.DROPPED and goto.reason is DropReason.LATE
    dropped = [e for e in events if getattr(e, "reason", None) is DropReason.LATE]
    assert len(dropped) == 1 and dropped[0].at_monotonic < t0 + 4.7
