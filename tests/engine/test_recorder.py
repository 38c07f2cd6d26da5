"""The recorder: records in order off the wire's threads, retried while the database is down;
relay ONs written before sending and refused at once while it is known to be down."""

from __future__ import annotations

import threading
from collections.abc import Callable
from datetime import UTC, datetime

import pytest

from scheduler.bus.place import BusPlace
from scheduler.engine.recorder import (
    RETRY_MAX_S,
    STALL_S,
    DeadlinePassedError,
    RecordedJournal,
    Recorder,
    Records,
)
from scheduler.engine.safety import MemoryJournal, OnEntry
from scheduler.errors import DatabaseUnavailableError
from scheduler.testing import FakeClock

MAIN = BusPlace("harbour", "sim://main", "main")

AT = datetime(2026, 3, 2, 10, tzinfo=UTC)


class FlakyStore(MemoryJournal):
    """A journal whose database is down while ``down`` is set."""

    def __init__(self) -> None:
        super().__init__()
        self.down = threading.Event()
        self.failures = 0
        self.changed = threading.Condition()
        self.runs: list[tuple[str, int]] = []
        self.ended: list[tuple[int, str]] = []
        self.audits: list[str] = []

    def _check(self) -> None:
        if self.down.is_set():
            with self.changed:
                self.failures += 1
                self.changed.notify_all()
            raise DatabaseUnavailableError("database at db:5432 is unavailable: refused")

    def record_on(self, *args: object, **kw: object) -> None:  # type: ignore[override]
        self._check()
        super().record_on(*args, **kw)  # type: ignore[arg-type]

    def record_off(self, *args: object, **kw: object) -> None:  # type: ignore[override]
        self._check()
        super().record_off(*args, **kw)  # type: ignore[arg-type]

    def start_run(self, *, name: str, **kw: object) -> int:
        self._check()
        self.runs.append((name, len(self.runs) + 1))
        return len(self.runs)

    def end_run(self, run_id: int, *, outcome: str, **kw: object) -> None:
        self._check()
        self.ended.append((run_id, outcome))

    def audit(self, *, action: str, **kw: object) -> int:
        self._check()
        self.audits.append(action)
        return len(self.audits)

    def close_open_runs(self, **kw: object) -> int:
        return 0

    def runs_of(self) -> list[str]:
        return [n for n, _ in self.runs]


def test_inline_recorder_writes_at_once() -> None:
    store = FlakyStore()
    records = Records(store, Recorder(FakeClock(), inline=True), engine="e")  # type: ignore[arg-type]
    handle = records.run_started(
        site="harbour",
        kind="tour",
        name="walk",
        camera="gate",
        bus="main",
        address=1,
        revision=3,
        at=AT,
    )
    records.run_ended(handle, outcome="completed", at=AT)
    assert store.runs == [("walk", 1)] and store.ended == [(1, "completed")]


def test_records_queue_while_the_database_is_down_and_land_in_order() -> None:
    store = FlakyStore()
    recorder = Recorder(FakeClock(autojump=True))
    records = Records(store, recorder, engine="e")  # type: ignore[arg-type]
    recorder.start()
    try:
        store.down.set()
        handle = records.run_started(
            site="harbour",
            kind="tour",
            name="walk",
            camera="gate",
            bus="main",
            address=1,
            revision=None,
            at=AT,
        )
        records.audit(actor="ops", action="goto 3", camera="gate", detail=None, at=AT)
        records.run_ended(handle, outcome="preempted", at=AT)
        with store.changed:
            # A second attempt means the first failure was handled (and the fault set).
            assert store.changed.wait_for(lambda: store.failures >= 2, timeout=5)
        assert recorder.fault is not None and "unavailable" in recorder.fault
        assert store.runs == []
        store.down.clear()
        recorder.stop(timeout=5)
    finally:
        store.down.clear()
        recorder.stop(timeout=1)
    assert store.runs == [("walk", 1)]
    assert store.audits == ["goto 3"]
    assert store.ended == [(1, "preempted")], "the end landed after its start, with its id"
    assert recorder.fault is None


def test_a_relay_on_is_refused_at_once_while_the_database_is_known_down() -> None:
    store = FlakyStore()
    clock = FakeClock()
    recorder = Recorder(clock)
    journal = RecordedJournal(store, recorder)
    recorder.start()
    try:
        store.down.set()
        with pytest.raises(DatabaseUnavailableError):
            journal.record_on(MAIN, 1, 3, since=AT, tag="wash")
        with pytest.raises(DatabaseUnavailableError, match="the database is unavailable"):
            journal.record_on(MAIN, 1, 3, since=AT, tag="wash")  # no wait: known down
        store.down.clear()
        clock.advance(2.0)  # a while later it is tried again, and works
        journal.record_on(MAIN, 1, 3, since=AT, tag="wash")
        assert [e.aux for e in store.open_entries()] == [3]
    finally:
        recorder.stop(timeout=2)


def test_an_off_queued_before_an_on_lands_before_it() -> None:
    store = FlakyStore()
    recorder = Recorder(FakeClock())
    journal = RecordedJournal(store, recorder)
    recorder.start()
    try:
        journal.record_on(MAIN, 1, 2, since=AT, tag="wipe")
        journal.record_off(MAIN, 1, 2, at=AT)
        journal.record_on(MAIN, 1, 2, since=AT, tag="wipe again")
        (entry,) = store.open_entries()
        assert entry.tag == "wipe again", "the OFF closed the first entry before the second ON"
    finally:
        recorder.stop(timeout=2)


def _eventually(condition: Callable[[], bool], within_s: float = 5.0) -> bool:
    """Whether ``condition`` holds within ``within_s`` of real time (another thread's
    state, not a timing claim)."""
    pause = threading.Event()
    for _ in range(int(within_s / 0.005)):
        if condition():
            return True
        pause.wait(0.005)
    return condition()


def test_with_a_probe_a_relay_on_is_refused_at_once_while_records_wait_to_be_retried() -> None:
    # The ON is asked for on the engine's thread: waiting there behind a record in its
    # back-off would hold up every camera's frames for the call's whole timeout.
    store = FlakyStore()
    clock = FakeClock()
    recorder = Recorder(clock, probe=store.open_entries)
    records = Records(store, recorder, engine="e")  # type: ignore[arg-type]
    journal = RecordedJournal(store, recorder)
    recorder.start()
    try:
        store.down.set()
        records.audit(actor="ops", action="goto 3", camera="gate", detail=None, at=AT)
        with store.changed:
            assert store.changed.wait_for(lambda: store.failures >= 1, timeout=5)
        # The store has failed; the recorder's thread notes the fault just after.
        assert _eventually(lambda: recorder.fault is not None), "the fault is never noted"
        assert recorder.backlog == 1, "the record in its back-off still counts as waiting"
        clock.advance(0.5)  # not yet time to retry the audit entry
        clock.advance(1.0)  # and the last relay ON was asked for long ago
        with pytest.raises(DatabaseUnavailableError, match="the database is unavailable"):
            recorder.call(lambda: journal.record_on(MAIN, 1, 3, since=AT, tag="wash"), "ON", 0.5)
        assert store.open_entries() == []
    finally:
        store.down.clear()
        recorder.stop(timeout=2)


def test_the_probe_notices_the_database_is_back_with_nothing_queued() -> None:
    store = FlakyStore()
    probes: list[bool] = []
    probed = threading.Condition()

    def probe() -> None:
        with probed:
            probes.append(store.down.is_set())
            probed.notify_all()
        if store.down.is_set():
            raise DatabaseUnavailableError("database at db:5432 is unavailable: refused")

    clock = FakeClock()
    recorder = Recorder(clock, probe=probe)
    journal = RecordedJournal(store, recorder)
    recorder.start()
    try:
        store.down.set()
        with pytest.raises(DatabaseUnavailableError):
            journal.record_on(MAIN, 1, 3, since=AT, tag="wash")
        assert recorder.fault is not None
        store.down.clear()
        with pytest.raises(DatabaseUnavailableError, match="the database is unavailable"):
            journal.record_on(MAIN, 1, 3, since=AT, tag="wash")  # not known to be back yet
        waited = 0.0
        while not probes or probes[-1]:
            assert waited <= RETRY_MAX_S, f"no probe within {RETRY_MAX_S} s: {probes}"
            seen = len(probes)
            clock.advance(0.5)
            waited += 0.5
            with probed:  # the writer may or may not probe at this instant
                probed.wait_for(lambda seen=seen: len(probes) > seen, timeout=0.05)
        for _ in range(1000):  # the fault is cleared right after the probe returns
            if recorder.fault is None:
                break
            threading.Event().wait(0.001)
        assert recorder.fault is None
        journal.record_on(MAIN, 1, 3, since=AT, tag="wash")
        assert [e.aux for e in store.open_entries()] == [3]
    finally:
        recorder.stop(timeout=2)


class FrozenStore(FlakyStore):
    """A journal whose writes hang while ``frozen`` is set (a server that stopped answering)."""

    def __init__(self) -> None:
        super().__init__()
        self.frozen = threading.Event()
        self.thaw = threading.Event()
        self.entered = threading.Event()

    def record_off(self, *args: object, **kw: object) -> None:  # type: ignore[override]
        if self.frozen.is_set():
            self.entered.set()
            self.thaw.wait(10)  # a bound only so a broken test ends
        super().record_off(*args, **kw)


def test_an_on_written_later_calls_back_on_the_writers_thread_behind_an_earlier_off() -> None:
    store = FlakyStore()
    clock = FakeClock()
    recorder = Recorder(clock)
    journal = RecordedJournal(store, recorder)
    recorder.start()
    answered = threading.Event()
    seen: list[tuple[BaseException | None, list[str], str]] = []

    def then(error: BaseException | None) -> None:
        tags = [e.tag for e in store.open_entries()]
        seen.append((error, tags, threading.current_thread().name))
        answered.set()

    try:
        journal.record_on(MAIN, 1, 2, since=AT, tag="wipe")
        journal.record_off(MAIN, 1, 2, at=AT)
        journal.record_on_then(
            OnEntry(MAIN, 1, 2, AT, "again"), deadline=clock.monotonic() + 1, then=then
        )
        assert answered.wait(5)
    finally:
        recorder.stop(timeout=2)
    assert seen == [(None, ["again"], "bbv-recorder")], "written after the OFF, then called"


def test_an_on_still_queued_at_its_deadline_is_not_written_and_the_stall_shows() -> None:
    store = FrozenStore()
    clock = FakeClock()
    recorder = Recorder(clock)
    journal = RecordedJournal(store, recorder)
    recorder.start()
    answers: list[BaseException | None] = []
    answered = threading.Event()

    def then(error: BaseException | None) -> None:
        answers.append(error)
        answered.set()

    try:
        store.frozen.set()
        journal.record_off(MAIN, 1, 2, at=AT)  # the write the server hangs on
        assert store.entered.wait(5)
        journal.record_on_then(
            OnEntry(MAIN, 1, 3, AT, "wash"), deadline=clock.monotonic() + 0.25, then=then
        )
        assert recorder.stalled_s() is None, "a write in hand is not a stall at once"
        clock.advance(STALL_S)
        stalled = recorder.stalled_s()
        assert stalled is not None and stalled >= STALL_S
        store.thaw.set()
        assert answered.wait(5)
    finally:
        store.frozen.clear()
        store.thaw.set()
        recorder.stop(timeout=2)
    (error,) = answers
    assert isinstance(error, DeadlinePassedError)
    assert store.open_entries() == [], "an ON that cannot be sent in time is not written"
    assert recorder.stalled_s() is None
