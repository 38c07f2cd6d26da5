"""Late frames and stalls: dropped (or reported) by policy, never a burst."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import pytest

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import BusEvent, DroppedFrame, DropReason, LatePolicy, SentFrame
from scheduler.bus.ticket import TicketState
from scheduler.protocol import GotoPreset, Stop, ZoomLensSpeed
from scheduler.testing import FakeClock

from .conftest import FakeLine, drive

FT = 80 / 9600


def test_frame_past_its_latest_deadline_is_dropped_not_sent(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock, events: list[BusEvent]
) -> None:
    bus = make_bus()
    bus.add_listener(events.append)
    t0 = clock.monotonic()
    for i in range(20):
        bus.submit(1 + i, ZoomLensSpeed(1), coalesce=False)
    late = bus.submit(50, GotoPreset(3), latest=t0 + 5 * FT)  # 20 ahead of it: cannot make it
    drive(bus, clock, t0 + 1.0)
    assert 50 not in [a for a, _ in line.commands()]
    assert late.state is TicketState.DROPPED
    assert late.reason is DropReason.LATE
    drops = [e for e in events if isinstance(e, DroppedFrame)]
    assert [(d.address, d.reason) for d in drops] == [(50, DropReason.LATE)]
    # It was dropped when its deadline passed, not when it would have been reached.
    assert drops[0].at_monotonic == pytest.approx(t0 + 5 * FT, abs=1e-6)
    assert bus.stats().drops[DropReason.LATE] == 1


def test_deadline_in_reach_is_met(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    t0 = clock.monotonic()
    for i in range(5):
        bus.submit(1 + i, ZoomLensSpeed(1), coalesce=False)
    ticket = bus.submit(50, GotoPreset(3), latest=t0 + 5 * FT)  # exactly its slot
    drive(bus, clock, t0 + 1.0)
    assert ticket.state is TicketState.SENT
    assert ticket.sent_at == pytest.approx([t0 + 5 * FT])


def test_send_late_policy_sends_and_reports(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock, events: list[BusEvent]
) -> None:
    bus = make_bus(late_policy=LatePolicy.SEND_LATE)
    bus.add_listener(events.append)
    t0 = clock.monotonic()
    for i in range(20):
        bus.submit(1 + i, ZoomLensSpeed(1), coalesce=False)
    bus.submit(50, GotoPreset(3), latest=t0 + 5 * FT)
    drive(bus, clock, t0 + 1.0)
    sent = [e for e in events if isinstance(e, SentFrame) and e.address == 50]
    assert len(sent) == 1
    assert sent[0].late
    assert sent[0].lateness == pytest.approx(20 * FT)
    assert bus.stats().late_sent == 1


def test_a_stall_is_followed_by_paced_frames_not_a_burst(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    t0 = clock.monotonic()
    line.stall = 1.0  # the first write blocks for a second (a stuck adapter)
    for i in range(30):
        bus.submit(1 + i, ZoomLensSpeed(i % 4), coalesce=False)
    expiring = bus.submit(60, GotoPreset(1), latest=t0 + 0.5)
    drive(bus, clock, t0 + 2.0)
    starts = line.starts()
    assert starts[0] == pytest.approx(t0)
    # The stalled frame may have gone out only as its write returned (t0 + 1): the next
    # waits a whole frame time after that, and all later ones keep the pace.
    assert starts[1] == pytest.approx(t0 + 1.0 + FT)
    assert [b - a for a, b in itertools.pairwise(starts[1:])] == pytest.approx([FT] * 28)
    assert expiring.state is TicketState.DROPPED
    assert len(starts) == 30


def test_lateness_statistics(make_bus: Callable[..., BusArbiter], clock: FakeClock) -> None:
    bus = make_bus()
    t0 = clock.monotonic()
    for i in range(100):
        bus.submit(1 + i % 96, ZoomLensSpeed(i % 4), coalesce=False, not_before=t0)
    drive(bus, clock, t0 + 2.0)
    stats = bus.stats()
    # Frame n waited n frame times behind the others: nearest-rank p50 is frame 50.
    assert stats.lateness_p50 == pytest.approx(49 * FT)
    assert stats.lateness_p99 == pytest.approx(98 * FT)
    assert stats.lateness_max == pytest.approx(99 * FT)


def test_stop_without_deadline_is_never_dropped_however_late(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    t0 = clock.monotonic()
    line.stall = 10.0
    bus.submit(1, GotoPreset(1))
    ticket = bus.submit(2, Stop(), copies=1)
    drive(bus, clock, t0 + 20.0)
    assert ticket.state is TicketState.SENT
