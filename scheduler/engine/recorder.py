"""The engine's writes to the database, off the wire's threads and in order.

Runs, audit entries and relay OFFs are written by one background thread, in the
order they happened, so a slow or absent database never holds up a frame. A write
that fails because the database is unavailable is retried (with back-off) until it
lands; the fault shows in ``bbv status`` meanwhile, and so does a write the database
has not answered for :data:`STALL_S` (a frozen server raises nothing).

Relay ONs are the exception: they must be on disk *before* the frame is sent. Nobody
waits for them: :meth:`Recorder.write_then` queues the ON (behind any earlier OFF of
the same relay, which keeps the journal in order) and calls back from the writer's
thread once it is written or has failed, and the caller sends the frame from that
callback, or not at all (see ``scheduler.engine.safety``). An ON still queued when
its deadline passes is not written: it will not be sent either. While the database
is known to be down the ON is refused at once, which keeps it off the wire: with no
journal, no relay is switched on. While the database is known down and nothing is
queued, the writer asks it with ``probe`` (a cheap read) every few seconds, so relay
ONs work again within :data:`RETRY_MAX_S` of its return.

``Recorder(inline=True)`` does everything at once on the caller's thread (tests).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Protocol, TypeVar

from scheduler.bus.place import BusPlace
from scheduler.clock import Clock
from scheduler.engine.feed import LogFeed, LogReader, audit_entry, first_seq, iso, run_entry
from scheduler.engine.safety import OnEntry, OpenRelay, RelayJournal
from scheduler.errors import DatabaseUnavailableError, StoreError

log = logging.getLogger(__name__)

T = TypeVar("T")

RETRY_INITIAL_S = 1.0
#: the longest back-off: also how long relay ONs stay refused after the database returns
RETRY_MAX_S = 5.0
#: how long a read the caller waits for (the relay journal at start) may take
CALL_TIMEOUT_S = 5.0
#: a write in hand this long shows as a database fault, though nothing failed yet
STALL_S = 2.0
MAX_BACKLOG = 100_000


class DeadlinePassedError(DatabaseUnavailableError):
    """A write waited in the queue past its deadline and was not made."""


@dataclass
class _Item:
    fn: Callable[[], Any]
    what: str
    done: threading.Event | None = None
    result: Any = None
    error: BaseException | None = None
    #: called on the writer's thread with the error (None: written); never retried
    then: Callable[[BaseException | None], None] | None = None
    deadline: float | None = None  # monotonic: not written at all once past it


class Recorder:
    """One writer thread for the engine's records."""

    def __init__(
        self,
        clock: Clock,
        *,
        inline: bool = False,
        probe: Callable[[], object] | None = None,
    ) -> None:
        self._clock = clock
        self._inline = inline
        self._probe = probe
        self._queue: queue.Queue[_Item | None] = queue.Queue(MAX_BACKLOG)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._poke = threading.Event()  # set on every put: ends the writer's idle probing
        self._in_hand = 0
        self._in_hand_since: float | None = None
        self._lock = threading.Lock()
        self.fault: str | None = None
        self.fault_since: datetime | None = None
        self.lost = 0
        self._last_call_attempt = float("-inf")

    # life cycle -------------------------------------------------------------------

    def start(self) -> None:
        if self._inline or self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="bbv-recorder", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Write what is queued (for at most ``timeout`` seconds), then stop."""
        if self._thread is None:
            return
        self._put(None)
        self._thread.join(timeout)
        self._stop.set()
        if self._thread.is_alive():
            log.warning("records still unwritten at shutdown: %d", self._queue.qsize())
        self._thread = None

    @property
    def backlog(self) -> int:
        return self._queue.qsize() + self._in_hand

    def stalled_s(self) -> float | None:
        """How long the write in hand has waited for the database, past :data:`STALL_S`."""
        since = self._in_hand_since
        if since is None:
            return None
        waited = self._clock.monotonic() - since
        return waited if waited >= STALL_S else None

    def _put(self, item: _Item | None, *, block: bool = True) -> None:
        self._queue.put(item, block=block)
        self._poke.set()

    # writing ----------------------------------------------------------------------

    def submit(self, fn: Callable[[], Any], what: str) -> None:
        """Write later, in order, retrying while the database is unavailable."""
        if self._inline or self._thread is None:
            self._attempt_once(_Item(fn, what))
            return
        try:
            self._put(_Item(fn, what), block=False)
        except queue.Full:
            self.lost += 1
            log.error("record dropped, backlog full: %s", what)

    def write_then(
        self,
        fn: Callable[[], object],
        what: str,
        *,
        deadline: float,
        then: Callable[[BaseException | None], None],
    ) -> None:
        """Write after everything queued before, once, then call ``then`` (writer's thread).

        Raises at once, calling nothing, while the database is known down. ``then`` gets
        :class:`DeadlinePassedError` if the write was still queued at ``deadline``.
        """
        if self._inline or self._thread is None:
            try:
                self._direct(fn, what)
            except BaseException as err:
                then(err)
                return
            then(None)
            return
        self._refuse_if_down(what)
        self._put(_Item(fn, what, then=then, deadline=deadline))

    def _refuse_if_down(self, what: str) -> None:
        now = self._clock.monotonic()
        if self.fault is not None and (
            self._probe is not None or now - self._last_call_attempt < RETRY_INITIAL_S
        ):
            # Known down: refuse at once instead of queueing what cannot be written in
            # time (the writer notices the database's return); without a probe, let one
            # attempt a second through.
            raise DatabaseUnavailableError(f"{what}: the database is unavailable ({self.fault})")
        self._last_call_attempt = now

    def call(self, fn: Callable[[], T], what: str, timeout: float = CALL_TIMEOUT_S) -> T:
        """Write or read now (after everything queued before); raise if it cannot be done."""
        if self._inline or self._thread is None:
            return self._direct(fn, what)
        self._refuse_if_down(what)
        item = _Item(fn, what, done=threading.Event())
        self._put(item)
        assert item.done is not None
        if not item.done.wait(timeout):
            raise DatabaseUnavailableError(f"{what}: the database did not answer in {timeout:g} s")
        if item.error is not None:
            raise item.error
        result: T = item.result
        return result

    def _direct(self, fn: Callable[[], T], what: str) -> T:
        try:
            result = fn()
        except StoreError as err:
            self._set_fault(str(err))
            raise
        self._clear_fault()
        return result

    def _attempt_once(self, item: _Item) -> None:
        try:
            item.fn()
            self._clear_fault()
        except Exception as err:
            self._set_fault(str(err))
            log.warning("could not record %s: %s", item.what, err)

    # the thread -------------------------------------------------------------------

    def _next(self) -> _Item | None:
        """The next item; while the database is known down and none comes, probe it."""
        delay = RETRY_INITIAL_S
        while True:
            if self.fault is None or self._probe is None:
                return self._queue.get()
            self._poke.clear()
            try:
                return self._queue.get_nowait()
            except queue.Empty:
                pass
            if self._clock.wait(self._poke, delay):
                continue  # something was queued (or the stop)
            try:
                self._probe()
            except Exception as err:
                self._set_fault(str(err))
                delay = min(delay * 2, RETRY_MAX_S)
                continue
            self._clear_fault()

    def _run(self) -> None:
        while True:
            item = self._next()
            if item is None:
                return
            if item.deadline is not None and self._clock.monotonic() > item.deadline:
                self._call_back(item, DeadlinePassedError(f"{item.what}: queued past its time"))
                continue
            # Counted from the moment it leaves the queue: a record being written, or
            # waiting out its back-off, is still not in the database.
            self._in_hand = 1
            self._in_hand_since = self._clock.monotonic()
            delay = RETRY_INITIAL_S
            while True:
                try:
                    item.result = item.fn()
                    self._clear_fault()
                    break
                except (DatabaseUnavailableError, OSError) as err:
                    if item.done is not None or item.then is not None:
                        item.error = err
                        self._set_fault(str(err))
                        break
                    self._set_fault(str(err))
                    log.warning(
                        "database unavailable writing %s; retrying in %gs", item.what, delay
                    )
                    stopped = self._clock.wait(self._stop, delay)
                    if stopped:
                        return
                    delay = min(delay * 2, RETRY_MAX_S)
                except Exception as err:
                    # A record the database refuses for good (a bug, a constraint): log it
                    # and go on, rather than holding up every record behind it.
                    item.error = err
                    log.error("could not record %s: %s", item.what, err)
                    break
            self._in_hand = 0
            self._in_hand_since = None
            if item.done is not None:
                item.done.set()
            self._call_back(item, item.error)

    def _call_back(self, item: _Item, error: BaseException | None) -> None:
        if item.then is None:
            return
        try:
            item.then(error)
        except Exception:
            log.exception("after %s", item.what)

    def _set_fault(self, message: str) -> None:
        with self._lock:
            if self.fault is None:
                self.fault_since = self._clock.now()
                log.error("database fault: %s", message)
            self.fault = message.splitlines()[0] if message else "unavailable"

    def _clear_fault(self) -> None:
        with self._lock:
            if self.fault is not None:
                log.info("database available again")
            self.fault = None
            self.fault_since = None


class StoreJournalLike(RelayJournal, LogReader, Protocol):
    """The store's Journal: the relay journal plus runs and audit."""

    def start_run(
        self,
        *,
        site: str,
        kind: str,
        name: str,
        camera: str,
        revision: int | None = None,
        bus: str | None = None,
        address: int | None = None,
        engine: str | None = None,
        at: datetime | None = None,
    ) -> int: ...

    def end_run(
        self, run_id: int, *, outcome: str, detail: str | None = None, at: datetime | None = None
    ) -> None: ...

    def close_open_runs(
        self,
        *,
        site: str,
        buses: Sequence[str] | None = None,
        outcome: str = "interrupted",
        detail: str = "the engine stopped while it ran",
        at: datetime | None = None,
    ) -> int: ...

    def audit(
        self,
        *,
        actor: str,
        action: str,
        source: str = "cli",
        camera: str | None = None,
        detail: dict[str, Any] | None = None,
        at: datetime | None = None,
    ) -> int: ...


class RecordedJournal:
    """The relay journal through the recorder: ON written before sending, OFF after.

    A :class:`~scheduler.engine.safety.DeferredJournal`: the guard hands it an ON and
    sends the frame from :meth:`record_on_then`'s callback, so nobody waits for it.
    """

    def __init__(self, journal: RelayJournal, recorder: Recorder) -> None:
        self._journal = journal
        self._recorder = recorder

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
        entry = OnEntry(place, address, aux, since, tag, camera, expected_off_by)
        self._recorder.call(lambda: entry.write_to(self._journal), entry.what)

    def record_on_then(
        self,
        entry: OnEntry,
        *,
        deadline: float,
        then: Callable[[BaseException | None], None],
    ) -> None:
        self._recorder.write_then(
            lambda: entry.write_to(self._journal), entry.what, deadline=deadline, then=then
        )

    def record_on_later(self, entry: OnEntry) -> None:
        self._recorder.submit(
            lambda: entry.write_to(self._journal), f"{entry.what} (sent unjournaled)"
        )

    def record_off(
        self, place: BusPlace, address: int, aux: int, *, at: datetime, reason: str = "off"
    ) -> None:
        self._recorder.submit(
            lambda: self._journal.record_off(place, address, aux, at=at, reason=reason),
            f"relay OFF of aux {aux} on {place.bus}:{address}",
        )

    def open_entries(self, place: BusPlace | None = None) -> Sequence[OpenRelay]:
        return self._recorder.call(
            lambda: self._journal.open_entries(place), "reading the relay journal"
        )


@dataclass
class RunHandle:
    """A run being recorded; ``id`` is filled in once the start is written."""

    id: int | None = None
    #: the run as the log feed was given it at its start
    shown: dict[str, Any] | None = None


class Records:
    """Runs and audit entries of one engine, written through the recorder."""

    def __init__(
        self,
        journal: StoreJournalLike | None,
        recorder: Recorder,
        *,
        engine: str,
        feed: LogFeed | None = None,
    ) -> None:
        self._journal = journal
        self._recorder = recorder
        self.engine = engine
        self.audited: list[dict[str, Any]] = []  # what went to the audit log (also in memory)
        #: the recent audit entries and relay changes, for live streams
        self.feed = feed if feed is not None else LogFeed(start=first_seq(time.time()))

    @property
    def journal(self) -> StoreJournalLike | None:
        """The store the records go to, for reading them back (None: no database)."""
        return self._journal

    def run_started(
        self,
        *,
        site: str,
        kind: str,
        name: str,
        camera: str,
        bus: str,
        address: int,
        revision: int | None,
        at: datetime,
    ) -> RunHandle:
        shown = run_entry(
            id=None,
            started_at=at,
            camera=camera,
            run=kind,
            name=name,
            revision=revision,
            bus=bus,
            address=address,
            ended_at=None,
            outcome=None,
            detail=None,
        )
        self.feed.add(shown)
        handle = RunHandle(shown=shown)
        journal = self._journal
        if journal is None:
            return handle

        def write() -> None:
            handle.id = journal.start_run(
                site=site,
                kind=kind,
                name=name,
                camera=camera,
                revision=revision,
                bus=bus,
                address=address,
                engine=self.engine,
                at=at,
            )

        self._recorder.submit(write, f"start of {kind} {name} on {camera}")
        return handle

    def run_ended(
        self, handle: RunHandle, *, outcome: str, at: datetime, detail: str | None = None
    ) -> None:
        if handle.shown is not None:
            self.feed.add(
                {**handle.shown, "ended_at": iso(at), "outcome": outcome, "detail": detail}
            )
        journal = self._journal
        if journal is None:
            return

        def write() -> None:
            if handle.id is not None:
                journal.end_run(handle.id, outcome=outcome, detail=detail, at=at)

        self._recorder.submit(write, f"end of run {handle.id}")

    def audit(
        self,
        *,
        actor: str,
        action: str,
        camera: str | None,
        detail: dict[str, Any] | None,
        at: datetime,
        source: str = "api",
    ) -> None:
        entry = {"actor": actor, "action": action, "camera": camera, "detail": detail, "at": at}
        self.audited.append(entry)
        del self.audited[:-1000]
        self.feed.add(
            audit_entry(
                id=None,
                at=at,
                camera=camera,
                actor=actor,
                source=source,
                action=action,
                detail=detail,
            )
        )
        journal = self._journal
        if journal is None:
            return
        self._recorder.submit(
            lambda: journal.audit(
                actor=actor, action=action, source=source, camera=camera, detail=detail, at=at
            ),
            f"audit of {action} on {camera}",
        )

    def ran_since(self, site: str, name: str, since: datetime) -> bool:
        """Whether a run of ``site``'s ``name`` started at or after ``since`` (False if
        unknown): another site's routine of that name is not this one."""
        journal = self._journal
        if journal is None:
            return False
        try:
            return bool(journal.runs(site=site, name=name, since=since, limit=1))
        except StoreError as err:
            log.warning("cannot tell whether %s ran since %s: %s", name, since, err)
            return False

    def close_open_runs(self, site: str, buses: Sequence[str], at: datetime) -> None:
        journal = self._journal
        if journal is None:
            return
        self._recorder.submit(
            lambda: journal.close_open_runs(site=site, buses=list(buses), at=at),
            "closing runs left open by the last engine",
        )
