"""The arbiter's surface: one writer per line, cancel, close, stats, listeners, threads."""

from __future__ import annotations

import itertools
import json
import os
from collections.abc import Callable
from pathlib import Path

import pytest

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import BusEvent, DroppedFrame, DropReason, PortState, SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.queue import QueuedFrame
from scheduler.bus.ticket import TicketState
from scheduler.errors import BusError, RangeError, SecondWriterError, TransportError
from scheduler.protocol import GotoPreset, Stop, ZoomLensSpeed, encode
from scheduler.testing import FakeClock

from .conftest import FakeLine, drive

FT = 80 / 9600


def test_second_arbiter_for_a_line_is_refused_until_the_first_closes(
    line: FakeLine, clock: FakeClock
) -> None:
    first = BusArbiter(line, clock=clock, name="sim://yard")
    with pytest.raises(SecondWriterError, match="sim://yard already has a bus arbiter"):
        BusArbiter(line, clock=clock, name="SIM://yard")  # the scheme's case is no matter
    first.close()
    BusArbiter(line, clock=clock, name="sim://yard").close()


def test_a_sim_line_has_one_writer_whatever_receivers_its_url_asks_for(
    line: FakeLine, clock: FakeClock
) -> None:
    first = BusArbiter(line, clock=clock, name="sim://yard?addresses=1-8")
    try:
        with pytest.raises(SecondWriterError, match="sim://yard already has a bus arbiter"):
            BusArbiter(line, clock=clock, name="sim://yard?addresses=1-4")
        with pytest.raises(SecondWriterError):
            BusArbiter(line, clock=clock, name="sim://yard")
    finally:
        first.close()


def test_one_device_under_two_names_is_one_line(tmp_path: Path, clock: FakeClock) -> None:
    device = tmp_path / "ttyUSB0"
    device.touch()
    alias = tmp_path / "by-id-adapter"
    os.symlink(device, alias)
    first = BusArbiter(str(device), clock=clock)
    try:
        with pytest.raises(SecondWriterError):
            BusArbiter(str(alias), clock=clock)
    finally:
        first.close()


def test_submit_refuses_bad_values(make_bus: Callable[..., BusArbiter], clock: FakeClock) -> None:
    bus = make_bus()
    with pytest.raises(RangeError, match="address must be 1-96, got 0"):
        bus.submit(0, Stop())
    with pytest.raises(BusError, match="not a command"):
        bus.submit(1, "stop")  # type: ignore[arg-type]
    t0 = clock.monotonic()
    with pytest.raises(BusError, match=r"latest deadline .* is before not-before"):
        bus.submit(1, Stop(), not_before=t0 + 1, latest=t0)
    with pytest.raises(BusError, match="copies must be 1-10"):
        bus.submit(1, Stop(), copies=0)
    assert bus.stats().queued == 0


def test_cancel_by_tag_prefix_and_by_predicate(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock, events: list[BusEvent]
) -> None:
    bus = make_bus()
    bus.add_listener(events.append)
    tour = [bus.submit(1 + i, GotoPreset(1), tag=f"tour:dusk:{i}") for i in range(3)]
    other = bus.submit(9, GotoPreset(2), tag="tour:dawn:0")
    untagged = bus.submit(10, ZoomLensSpeed(1))
    assert bus.cancel("tour:dusk:") == 3
    assert bus.cancel(lambda item: item.address == 10) == 1
    drive(bus, clock, clock.monotonic() + 0.1)
    assert all(t.reason is DropReason.CANCELLED for t in tour)
    assert untagged.reason is DropReason.CANCELLED
    assert other.state is TicketState.SENT
    assert line.commands() == [(9, GotoPreset(2))]
    cancelled = [e for e in events if isinstance(e, DroppedFrame)]
    assert {e.tag for e in cancelled} == {"tour:dusk:0", "tour:dusk:1", "tour:dusk:2", None}


def test_cancel_predicate_sees_the_queued_frame(make_bus: Callable[..., BusArbiter]) -> None:
    bus = make_bus()
    bus.submit(5, GotoPreset(7), lane=Lane.MANUAL, tag="x")
    seen: list[QueuedFrame] = []
    bus.cancel(lambda item: seen.append(item) or False)
    assert [(q.address, q.command, q.lane, q.tag) for q in seen] == [
        (5, GotoPreset(7), Lane.MANUAL, "x")
    ]


def test_close_drops_what_is_queued_and_frees_the_line(
    line: FakeLine, clock: FakeClock, events: list[BusEvent]
) -> None:
    bus = BusArbiter(line, clock=clock, name="fake://closing")
    bus.add_listener(events.append)
    bus.open()
    ticket = bus.submit(1, GotoPreset(1))
    bus.close(drain=False)
    assert ticket.reason is DropReason.CLOSED
    assert bus.state is PortState.CLOSED
    assert any(isinstance(e, DroppedFrame) and e.reason is DropReason.CLOSED for e in events)
    with pytest.raises(BusError, match="is closed"):
        bus.submit(1, Stop())
    BusArbiter(line, clock=clock, name="fake://closing").close()


def test_listener_that_raises_does_not_stop_the_line(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    heard: list[BusEvent] = []

    def broken(event: BusEvent) -> None:
        raise RuntimeError("listener bug")

    bus.add_listener(broken)
    bus.add_listener(heard.append)
    bus.submit(1, GotoPreset(1))
    bus.submit(2, GotoPreset(1))
    drive(bus, clock, clock.monotonic() + 0.1)
    assert len(line.writes) == 2
    assert len([e for e in heard if isinstance(e, SentFrame)]) == 2
    bus.remove_listener(heard.append)


def test_stats_snapshot(make_bus: Callable[..., BusArbiter], clock: FakeClock) -> None:
    bus = make_bus(stats_window=1.0)
    t0 = clock.monotonic()
    for i in range(240):
        bus.submit(1 + i % 96, ZoomLensSpeed(i % 4), coalesce=False)
    bus.submit(7, GotoPreset(1), lane=Lane.MANUAL, not_before=t0 + 100)
    drive(bus, clock, t0 + 1.5 - FT / 2)
    stats = bus.stats()
    assert stats.state is PortState.OPEN
    assert stats.frames_sent == 180  # 1.5 s at 120 frames/s
    assert stats.bytes_sent == 180 * 8
    assert stats.frames_per_second == pytest.approx(120.0, abs=1.0)
    assert stats.utilisation == pytest.approx(1.0, abs=0.01)
    depths = {Lane.SAFETY: 0, Lane.MANUAL: 1, Lane.SCHEDULED: 60, Lane.BACKGROUND: 0}
    assert stats.queue_depth == depths
    assert stats.last_frames[96].command == "zoom-speed 3"
    data = stats.as_dict()
    json.dumps(data)  # ready for --json
    assert data["queue_depth"] == {"safety": 0, "manual": 1, "scheduled": 60, "background": 0}
    assert data["state"] == "open"
    assert data["drops"]["late"] == 0


def test_stats_of_an_idle_line(make_bus: Callable[..., BusArbiter]) -> None:
    data = make_bus().stats().as_dict()
    assert data["frames_sent"] == 0
    assert data["lateness_s"] == {"p50": None, "p99": None, "max": None}


def test_pump_refused_while_the_thread_runs(autojump_clock: FakeClock) -> None:
    bus = BusArbiter(FakeLine(autojump_clock), clock=autojump_clock, name="fake://threaded")
    with bus, pytest.raises(BusError, match="runs its own thread"):
        bus.pump()


def test_threaded_arbiter_on_a_fake_clock_sends_and_drains(autojump_clock: FakeClock) -> None:
    line = FakeLine(autojump_clock)
    with BusArbiter(line, clock=autojump_clock, name="fake://thread") as bus:
        tickets = [bus.submit(1 + i, ZoomLensSpeed(i % 4), coalesce=False) for i in range(20)]
        stop = bus.submit(50, Stop(), lane=Lane.SAFETY)
        assert stop.wait() is TicketState.SENT  # both copies out
        for ticket in tickets:
            assert ticket.wait() is TicketState.SENT
    assert bus.state is PortState.CLOSED
    assert len(line.writes) == 22
    starts = line.starts()
    assert min(b - a for a, b in itertools.pairwise(starts)) >= FT * 0.99 - 1e-9


def test_context_manager_releases_the_line_when_the_port_is_missing(clock: FakeClock) -> None:
    line = FakeLine(clock)
    line.refuse = 1
    with (
        pytest.raises(TransportError, match="no such device"),
        BusArbiter(line, clock=clock, name="fake://gone"),
    ):
        pass
    BusArbiter(line, clock=clock, name="fake://gone").close()


def test_a_ticket_wakes_a_waiter_whenever_it_started_waiting(clock: FakeClock) -> None:
    # The ticket makes its event only when someone waits: a waiter that comes before,
    # or after, the ticket is resolved returns with the final state either way.
    import threading

    from scheduler.bus.ticket import Ticket

    early = Ticket(1, Stop(), encode(1, Stop()), lane=Lane.SAFETY, tag=None, clock=clock)
    early._add_copy()
    states: list[TicketState] = []
    waiter = threading.Thread(target=lambda: states.append(early.wait()))
    waiter.start()
    early._copy_sent(clock.monotonic())
    waiter.join(5.0)
    assert states == [TicketState.SENT]
    late = Ticket(2, Stop(), encode(2, Stop()), lane=Lane.SAFETY, tag=None, clock=clock)
    late._add_copy()
    late._copy_dropped(DropReason.CANCELLED)
    assert late.done
    assert late.wait(0) is TicketState.DROPPED
