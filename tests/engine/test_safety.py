"""The relay journal, the watchdog, and OFF/stop/home at start and shutdown."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import pytest

from scheduler.bus.lanes import Lane
from scheduler.bus.place import BusPlace
from scheduler.bus.ticket import TicketState
from scheduler.engine.buses import ScheduledLateness
from scheduler.engine.safety import (
    ON_JOURNAL_BOUND_S,
    BusGuard,
    DeferredJournal,
    JournaledOn,
    MemoryJournal,
    OpenRelay,
    RelayKey,
    WatchdogThread,
)
from scheduler.engine.testing import HeldJournal
from scheduler.errors import DatabaseUnavailableError
from scheduler.protocol import AuxOff, AuxOn, Command, GotoPreset, Move, Pan, RunPatrol, Stop
from scheduler.testing import FakeClock

MAIN = BusPlace("harbour", "sim://main", "main")


@dataclass
class Sent:
    address: int
    command: Command
    lane: Lane
    not_before: float | None
    tag: str
    journal_open: bool


@dataclass
class Sink:
    """Records submissions, and what the journal said at the moment of each."""

    journal: MemoryJournal
    frames: list[Sent] = field(default_factory=list)

    def submit(
        self,
        address: int,
        command: Command,
        *,
        lane: Lane,
        not_before: float | None = None,
        latest: float | None = None,
        tag: str = "",
        block: bool = True,
    ) -> object:
        is_open = any(e.address == address for e in self.journal.open_entries())
        self.frames.append(Sent(address, command, lane, not_before, tag, is_open))
        return None


class BrokenJournal(MemoryJournal):
    def record_on(
        self,
        place: BusPlace,
        address: int,
        aux: int,
        *,
        since: datetime,
        tag: str,
        camera: str | None = None,
        expected_off_by: datetime | None = None,
    ) -> None:
        raise OSError("database is down")


def make(
    clock: FakeClock, journal: MemoryJournal | None = None, limit: float = 30.0
) -> tuple[BusGuard, Sink, MemoryJournal]:
    journal = journal or MemoryJournal()
    sink = Sink(journal)
    guard = BusGuard(
        MAIN,
        sink,
        journal,
        clock,
        max_on_s=lambda address, aux: limit,
        home_preset=lambda address: 1 if address == 2 else None,
        addresses=[1, 2],
    )
    return guard, sink, journal


def test_an_on_is_journaled_before_it_is_submitted(clock: FakeClock) -> None:
    guard, sink, journal = make(clock)
    guard.submit(1, AuxOn(3), lane=Lane.SCHEDULED, tag="wash")
    assert sink.frames[0].journal_open, "the journal held the ON when the arbiter got it"
    (entry,) = journal.open_entries(MAIN)
    assert (entry.address, entry.aux, entry.tag, entry.camera) == (1, 3, "wash", "1")
    assert entry.since == clock.now()
    assert entry.expected_off_by is not None
    assert (entry.expected_off_by - entry.since).total_seconds() == 30.0


def test_an_on_the_journal_cannot_record_is_not_sent(clock: FakeClock) -> None:
    guard, sink, _ = make(clock, BrokenJournal())
    with pytest.raises(OSError):
        guard.submit(1, AuxOn(3), lane=Lane.SCHEDULED)
    assert sink.frames == []


def test_the_journal_closes_when_the_off_is_sent_not_when_queued(clock: FakeClock) -> None:
    guard, _, journal = make(clock)
    guard.submit(1, AuxOn(3), lane=Lane.SCHEDULED)
    guard.on_sent(1, AuxOn(3))
    guard.submit(1, AuxOff(3), lane=Lane.SCHEDULED)
    assert journal.open_entries() != [], "queued is not sent"
    guard.on_sent(1, AuxOff(3), tag="r1:t#3")
    assert journal.open_entries() == []
    assert guard.watchdog.armed() == []
    assert journal.history[-1][3] == "off"


def test_the_watchdog_switches_off_at_the_limit_in_the_safety_lane(clock: FakeClock) -> None:
    guard, sink, _ = make(clock, limit=30.0)
    guard.submit(1, AuxOn(2), lane=Lane.MANUAL)
    clock.advance(0.5)
    guard.on_sent(1, AuxOn(2))
    clock.advance(29.9)
    assert guard.check_watchdog() == [], "limit counts from the frame leaving"
    assert guard.next_deadline() == pytest.approx(clock.monotonic() + 0.1)
    clock.advance(0.1)
    assert guard.check_watchdog() == [RelayKey("main", 1, 2)]
    last = sink.frames[-1]
    assert (last.address, last.command, last.lane, last.tag) == (
        1,
        AuxOff(2),
        Lane.SAFETY,
        "watchdog",
    )


def test_the_watchdog_resends_an_off_that_never_left(clock: FakeClock) -> None:
    guard, sink, journal = make(clock, limit=10.0)
    guard.submit(1, AuxOn(2), lane=Lane.MANUAL)
    guard.on_sent(1, AuxOn(2))
    clock.advance(10.0)
    assert guard.check_watchdog() == [RelayKey("main", 1, 2)]
    clock.advance(0.5)
    assert guard.check_watchdog() == [], "not yet: the first OFF may still be queued"
    clock.advance(0.5)
    assert guard.check_watchdog() == [RelayKey("main", 1, 2)]
    guard.on_sent(1, AuxOff(2), tag="watchdog")
    clock.advance(5.0)
    assert guard.check_watchdog() == []
    assert journal.history[-1][3] == "watchdog", "the journal says why it was closed"
    assert [f.command for f in sink.frames].count(AuxOff(2)) == 2


def test_a_repeated_on_restarts_the_limit(clock: FakeClock) -> None:
    guard, _, _ = make(clock, limit=10.0)
    guard.on_sent(1, AuxOn(1))
    clock.advance(8.0)
    guard.on_sent(1, AuxOn(1))
    clock.advance(8.0)
    assert guard.check_watchdog() == []


def test_an_on_that_was_planned_but_never_sent_is_still_guarded(clock: FakeClock) -> None:
    """A queued ON that was cancelled leaves a journal entry; the watchdog closes it."""
    guard, sink, _ = make(clock, limit=10.0)
    guard.submit(1, AuxOn(3), lane=Lane.SCHEDULED, not_before=clock.monotonic() + 2)
    clock.advance(12.0)
    assert guard.check_watchdog() == [RelayKey("main", 1, 3)]
    assert sink.frames[-1].command == AuxOff(3)


@pytest.mark.parametrize(
    ("other", "why"),
    [
        (BusPlace("harbour", "sim://other", "other"), "another bus of the site"),
        (BusPlace("harbour", "sim://spare", "main"), "a bus of this name on another line"),
        (BusPlace("quarry", "sim://main", "main"), "another site's bus of this name and port"),
    ],
)
def test_startup_switches_off_what_the_journal_shows_at_this_bus_s_place_only(
    clock: FakeClock, other: BusPlace, why: str
) -> None:
    journal = MemoryJournal()
    since = datetime(2026, 1, 1, tzinfo=UTC)
    journal.record_on(MAIN, 4, 3, camera="gate", since=since, expected_off_by=since, tag="wash")
    journal.record_on(other, 4, 2, camera="yard", since=since, expected_off_by=since, tag="wiper")
    guard, sink, _ = make(clock, journal)
    entries = guard.startup_off()
    assert [(e.address, e.aux) for e in entries] == [(4, 3)], why
    assert [(f.address, f.command, f.lane) for f in sink.frames] == [(4, AuxOff(3), Lane.SAFETY)]
    guard.on_sent(4, AuxOff(3))
    guard.on_sent(4, AuxOff(2))  # the same address and aux, at this bus's place: not other's
    assert [e.place for e in journal.open_entries()] == [other], why


def test_startup_stop_reaches_every_camera(clock: FakeClock) -> None:
    guard, sink, _ = make(clock)
    guard.startup_stop([2, 1])
    assert [(f.address, f.command, f.lane) for f in sink.frames] == [
        (1, Stop(), Lane.SAFETY),
        (2, Stop(), Lane.SAFETY),
    ]


def test_shutdown_stops_movers_switches_relays_off_and_homes(clock: FakeClock) -> None:
    guard, sink, journal = make(clock)
    guard.on_sent(1, Move(pan=Pan.LEFT))
    guard.submit(2, AuxOn(1), lane=Lane.SCHEDULED)
    guard.on_sent(2, AuxOn(1))
    guard.on_sent(2, RunPatrol(1))
    now = clock.now()
    journal.record_on(MAIN, 3, 3, camera="c3", since=now, expected_off_by=now, tag="crash")
    sink.frames.clear()
    frames = guard.shutdown([1, 2])
    assert frames == [
        (1, Stop()),
        (2, Stop()),
        (2, AuxOff(1)),
        (3, AuxOff(3)),
        (2, GotoPreset(1)),
    ], "stops first, then OFFs, then home presets"
    assert all(f.lane is Lane.SAFETY for f in sink.frames)


def test_wire_state_follows_sent_frames(clock: FakeClock) -> None:
    guard, _, _ = make(clock)
    guard.on_sent(1, Move(pan=Pan.RIGHT), tag="tour:a#1")
    assert guard.wire(1).moving
    guard.on_sent(1, Stop())
    wire = guard.wire(1)
    assert not wire.moving and wire.moved
    assert wire.last_command == Stop() and wire.last_sent_wall == clock.now()


class UnreadableJournal(MemoryJournal):
    """A journal whose reads fail: the database went away before the stop."""

    def open_entries(self, bus: str | None = None) -> list[OpenRelay]:
        raise DatabaseUnavailableError("database at db:5432 is unavailable: refused")


def test_shutdown_without_the_journal_still_stops_switches_off_and_homes(
    clock: FakeClock,
) -> None:
    sink = Sink(MemoryJournal())
    guard = BusGuard(
        MAIN,
        sink,
        UnreadableJournal(),
        clock,
        max_on_s=lambda address, aux: 30.0,
        home_preset=lambda address: 1 if address == 2 else None,
        addresses=[1, 2],
    )
    guard.on_sent(1, Move(pan=Pan.LEFT))
    guard.on_sent(2, AuxOn(1))
    frames = guard.shutdown([1, 2])
    assert frames == [(1, Stop()), (2, AuxOff(1)), (2, GotoPreset(1))]
    assert [(f.address, f.command) for f in sink.frames] == frames


def test_scheduled_lateness_leaves_out_frames_due_during_the_startup_burst() -> None:
    lateness = ScheduledLateness()
    lateness.startup_done(100.00)  # the arbiter sent one before the count was told
    lateness.sent(100.01, 0.0)
    lateness.startup_submitted(2)
    lateness.sent(100.02, 0.02)  # one start-up frame still queued
    lateness.startup_done(100.03)
    lateness.sent(100.08, 0.08)  # due at 100.00, held behind the burst
    lateness.sent(101.0, 0.0005)
    lateness.sent(102.0, 0.0015)
    n, p50, p99, top = lateness.snapshot()
    assert (n, p50, p99, top) == (2, 0.0005, 0.0015, 0.0015)


class Stamped(Sink):
    """A sink that notes the fake-clock time of each OFF and sets an event for it."""

    def __init__(self, journal: MemoryJournal, clock: FakeClock) -> None:
        super().__init__(journal)
        self.clock = clock
        self.offs: list[float] = []
        self.off_sent = threading.Event()

    def submit(self, address: int, command: Command, **kw: Any) -> object:
        super().submit(address, command, **kw)
        if isinstance(command, AuxOff):
            self.offs.append(self.clock.monotonic())
            self.off_sent.set()
        return None


def test_the_watchdog_thread_cuts_a_relay_with_nobody_else_ticking(clock: FakeClock) -> None:
    # Nothing but the watchdog's own thread calls check_watchdog here: the engine's
    # thread might as well be stuck.
    journal = MemoryJournal()
    sink = Stamped(journal, clock)
    guard = BusGuard(MAIN, sink, journal, clock, max_on_s=lambda a, x: 30.0, addresses=[1])
    dog = WatchdogThread(guard, clock).start()
    try:
        guard.submit(1, AuxOn(2), lane=Lane.MANUAL)
        guard.on_sent(1, AuxOn(2))
        on_at = clock.monotonic()
        clock.advance(30.0)
        # A bound on real time only so that a broken thread fails instead of hanging.
        assert sink.off_sent.wait(10), "the watchdog thread sent the OFF"
        assert sink.offs == [on_at + 30.0], "at the limit, not later"
        assert sink.frames[-1].tag == "watchdog"
    finally:
        dog.stop()
    assert not dog.running


def test_the_watchdog_thread_ends_with_its_bus(clock: FakeClock) -> None:
    guard, _, _ = make(clock)
    alive = threading.Event()
    alive.set()
    dog = WatchdogThread(guard, clock, alive=alive.is_set).start()
    alive.clear()
    clock.advance(2.0)  # past its idle look
    dog.join(timeout=10)
    assert not dog.running, "ended by itself once its bus closed"


def held(clock: FakeClock) -> tuple[BusGuard, Sink, HeldJournal]:
    journal = HeldJournal()
    guard, sink, _ = make(clock, journal)
    assert isinstance(journal, DeferredJournal)
    return guard, sink, journal


def test_with_a_deferred_journal_the_on_waits_for_its_entry_not_the_caller(
    clock: FakeClock,
) -> None:
    guard, sink, journal = held(clock)
    outcome = guard.submit(1, AuxOn(3), lane=Lane.SCHEDULED, tag="wash")
    assert isinstance(outcome, JournaledOn) and outcome.state is TicketState.PENDING
    assert sink.frames == [], "not handed to the bus before the entry is on disk"
    clock.advance(0.2)
    journal.land()
    (frame,) = sink.frames
    assert frame.command == AuxOn(3) and frame.journal_open
    assert outcome.state is TicketState.SENT
    assert guard.watchdog.deadline(RelayKey("main", 1, 3)) is not None


@pytest.mark.parametrize(
    ("answered_after", "sent"),
    [
        (ON_JOURNAL_BOUND_S, True),  # at the bound: still in time
        (ON_JOURNAL_BOUND_S + 0.01, False),  # past it: never sent late
        (5.0, False),  # a frozen database that came back
    ],
)
def test_an_on_is_sent_within_the_bound_of_its_time_or_not_at_all(
    clock: FakeClock, answered_after: float, sent: bool
) -> None:
    guard, sink, journal = held(clock)
    due = clock.monotonic() + 0.5
    outcome = guard.submit(1, AuxOn(3), lane=Lane.SCHEDULED, not_before=due, tag="wash")
    clock.advance_to(due + answered_after)
    journal.land()
    assert [f.command for f in sink.frames] == ([AuxOn(3)] if sent else [])
    assert isinstance(outcome, JournaledOn)
    if not sent:
        assert outcome.state is TicketState.DROPPED
        assert outcome.why is not None and "to record it" in outcome.why
        assert journal.open_entries() == [], "the entry of the unsent ON is closed"
        assert journal.history[-1][3] == "not sent"
        assert guard.watchdog.armed() == []


def test_an_on_whose_off_left_while_it_was_journaled_is_not_sent(clock: FakeClock) -> None:
    guard, sink, journal = held(clock)
    guard.submit(1, AuxOn(3), lane=Lane.SCHEDULED)
    guard.submit(1, AuxOff(3), lane=Lane.SAFETY)
    guard.on_sent(1, AuxOff(3))
    journal.land()
    assert [f.command for f in sink.frames] == [AuxOff(3)], "never an ON after its OFF"


def test_a_failed_entry_keeps_the_on_off_the_wire(clock: FakeClock) -> None:
    guard, sink, journal = held(clock)
    outcome = guard.submit(1, AuxOn(3), lane=Lane.SCHEDULED)
    journal.land(DatabaseUnavailableError("database at db:5432 is unavailable: timeout"))
    assert sink.frames == []
    assert isinstance(outcome, JournaledOn) and outcome.state is TicketState.DROPPED
    assert (
        outcome.why
        == "the relay journal could not record it (database at db:5432 is unavailable: timeout)"
    )
    journal.down = True
    with pytest.raises(DatabaseUnavailableError):
        guard.submit(1, AuxOn(3), lane=Lane.SCHEDULED)  # known down: refused at once
    assert sink.frames == []


def test_an_unsent_on_leaves_the_entry_of_a_relay_that_is_on_anyway(clock: FakeClock) -> None:
    guard, sink, journal = held(clock)
    guard.submit(1, AuxOn(3), lane=Lane.SCHEDULED)
    journal.land()
    guard.on_sent(1, AuxOn(3))
    guard.submit(1, AuxOn(3), lane=Lane.SCHEDULED)  # a repeat, say a manual one
    clock.advance(1.0)
    journal.land()
    assert [f.command for f in sink.frames] == [AuxOn(3)], "the late repeat was not sent"
    assert [e.aux for e in journal.open_entries()] == [3], "the relay is on: its entry stays"


def test_an_on_still_unwritten_at_its_deadline_is_refused_then_not_when_the_write_lands(
    clock: FakeClock,
) -> None:
    guard, sink, journal = held(clock)
    outcome = guard.submit(1, AuxOn(3), lane=Lane.SCHEDULED, tag="wash")
    assert guard.next_deadline() == pytest.approx(clock.monotonic() + ON_JOURNAL_BOUND_S)
    clock.advance(ON_JOURNAL_BOUND_S)
    guard.check_watchdog()  # the watchdog thread, at the deadline
    assert isinstance(outcome, JournaledOn) and outcome.state is TicketState.DROPPED
    assert outcome.why is not None and "has not recorded it" in outcome.why
    assert guard.next_deadline() is None, "nothing left to wait for"
    journal.land()  # the frozen database answers at last
    assert sink.frames == [], "never sent late"
    assert journal.open_entries() == [] and journal.history[-1][3] == "not sent"
