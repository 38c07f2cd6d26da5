"""Fail-safe relays and motion: the relay journal, the watchdog, OFF at start and stop.

Every frame the engine sends to a bus goes through that bus's :class:`BusGuard`,
which keeps four promises:

* an aux ON is written to the :class:`RelayJournal` *before* it is handed to the
  arbiter (if the journal cannot record it, the ON is not sent), so a process that
  dies with a relay on leaves a trace the next start can act on. Nobody waits for
  that write: with a :class:`DeferredJournal` the ON is queued to the database's
  writer and handed to the arbiter from its callback; an ON whose entry is not on disk
  :data:`ON_JOURNAL_BOUND_S` after it was due is not sent at all (its answer says
  so), nor one whose OFF has left meanwhile, so a relay never switches on late or
  out of order, whatever the database does. The outputs the site names in
  ``defaults.relays_without_journal`` (lights, by default) are the exception: they
  switch on at their time and their entry follows when the database answers;
* every ON has a maximum on-time; the :class:`RelayWatchdog` sends the OFF in the
  SAFETY lane when it runs out, whoever forgot it, from a thread of its own
  (:class:`WatchdogThread`), so that a stalled engine still has its relays cut on time;
* at start, relays the journal still shows ON are switched OFF before anything else
  (:meth:`BusGuard.startup_off`), then every camera gets a stop;
* at shutdown every camera that moved gets a stop, every relay an OFF, and cameras
  with a home preset go there (:meth:`BusGuard.shutdown`).

The guard learns what really reached the wire from the arbiter's sent-frame
listener (:meth:`BusGuard.on_sent`): a relay counts as ON from the moment its frame
left, and the journal entry is closed only when the OFF has left, never when it is
merely queued.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Protocol, runtime_checkable

from scheduler.bus.lanes import Lane
from scheduler.bus.place import BusPlace
from scheduler.bus.ticket import Ticket, TicketState
from scheduler.clock import Clock
from scheduler.errors import BbvError
from scheduler.protocol import AuxOff, AuxOn, Command, GotoPreset, Stop

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True, order=True)
class RelayKey:
    bus: str
    address: int
    aux: int


class OpenRelay(Protocol):
    """A relay the journal shows ON (the store's ``RelayRecord`` is one)."""

    @property
    def site(self) -> str: ...

    @property
    def line(self) -> str: ...

    @property
    def bus(self) -> str: ...

    @property
    def address(self) -> int: ...

    @property
    def aux(self) -> int: ...

    @property
    def since(self) -> datetime: ...

    @property
    def tag(self) -> str: ...

    @property
    def camera(self) -> str | None: ...


@dataclass(frozen=True, slots=True)
class JournalEntry:
    """A relay the in-memory journal shows ON."""

    place: BusPlace
    address: int
    aux: int
    since: datetime
    tag: str = ""
    camera: str | None = None
    expected_off_by: datetime | None = None

    @property
    def site(self) -> str:
        return self.place.site

    @property
    def line(self) -> str:
        return self.place.line

    @property
    def bus(self) -> str:
        return self.place.bus


class RelayJournal(Protocol):
    """Durable record of relays that are (or may be) ON, keyed by the bus's place (its
    site and line, :class:`~scheduler.bus.place.BusPlace`), address and aux.

    ``scheduler.store.journal.Journal`` implements it on the database.
    """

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
        """Note that a relay is about to be switched ON (called before sending).

        ``expected_off_by`` is when the watchdog will have switched it OFF at the latest.
        """
        ...

    def record_off(
        self, place: BusPlace, address: int, aux: int, *, at: datetime, reason: str = "off"
    ) -> None:
        """Note that a relay's OFF has been sent."""
        ...

    def open_entries(self, place: BusPlace | None = None) -> Sequence[OpenRelay]:
        """Relays recorded ON and not yet OFF (at ``place``: its site's on its line;
        or everywhere)."""
        ...


@dataclass(frozen=True, slots=True)
class OnEntry:
    """The journal entry of one relay ON, as :meth:`RelayJournal.record_on` takes it."""

    place: BusPlace
    address: int
    aux: int
    since: datetime
    tag: str
    camera: str | None = None
    expected_off_by: datetime | None = None

    @property
    def what(self) -> str:
        return f"relay ON of aux {self.aux} on {self.place.bus}:{self.address}"

    def write_to(self, journal: RelayJournal) -> None:
        journal.record_on(
            self.place,
            self.address,
            self.aux,
            since=self.since,
            tag=self.tag,
            camera=self.camera,
            expected_off_by=self.expected_off_by,
        )


@runtime_checkable
class DeferredJournal(RelayJournal, Protocol):
    """A relay journal whose ON is written by another thread, which calls back."""

    def record_on_then(
        self,
        entry: OnEntry,
        *,
        deadline: float,
        then: Callable[[BaseException | None], None],
    ) -> None:
        """Queue ``entry``; ``then(None)`` once on disk, ``then(error)`` if not.

        Raises at once (and calls nothing) when it is known that it cannot be written.
        ``deadline`` (monotonic): past it, the entry need not be written at all.
        """
        ...

    def record_on_later(self, entry: OnEntry) -> None:
        """Queue ``entry``, in order with the rest, retried until it lands."""
        ...


class MemoryJournal:
    """A :class:`RelayJournal` in memory (tests, and runs without a database)."""

    def __init__(self) -> None:
        self._open: dict[tuple[BusPlace, int, int], JournalEntry] = {}
        self._lock = threading.Lock()
        #: (on | off, the relay's key on its bus, when, tag or reason)
        self.history: list[tuple[str, RelayKey, datetime, str]] = []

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
        with self._lock:
            entry = JournalEntry(place, address, aux, since, tag, camera, expected_off_by)
            self._open.setdefault((place, address, aux), entry)
            self.history.append(("on", RelayKey(place.bus, address, aux), since, tag))

    def record_off(
        self, place: BusPlace, address: int, aux: int, *, at: datetime, reason: str = "off"
    ) -> None:
        with self._lock:
            self._open.pop((place, address, aux), None)
            self.history.append(("off", RelayKey(place.bus, address, aux), at, reason))

    def open_entries(self, place: BusPlace | None = None) -> list[JournalEntry]:
        with self._lock:
            return sorted(
                (
                    e
                    for e in self._open.values()
                    if place is None or (e.site, e.line) == (place.site, place.line)
                ),
                key=lambda e: (e.place, e.address, e.aux),
            )


class FrameSink(Protocol):
    """What the guard needs from a bus arbiter."""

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
    ) -> object: ...


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


class RelayWatchdog:
    """Deadlines (monotonic seconds) by which each ON relay must be OFF."""

    def __init__(self) -> None:
        self._deadlines: dict[RelayKey, float] = {}

    def arm(self, key: RelayKey, deadline: float) -> None:
        """Arm (or re-arm: a repeated ON restarts the limit) the watchdog of ``key``."""
        self._deadlines[key] = deadline

    def disarm(self, key: RelayKey) -> None:
        self._deadlines.pop(key, None)

    def deadline(self, key: RelayKey) -> float | None:
        return self._deadlines.get(key)

    def next_deadline(self) -> float | None:
        return min(self._deadlines.values(), default=None)

    def due(self, now: float) -> list[RelayKey]:
        """Keys whose limit has run out; they stay armed until their OFF is seen sent."""
        return sorted(k for k, d in self._deadlines.items() if d <= now)

    def armed(self) -> list[RelayKey]:
        return sorted(self._deadlines)


@dataclass
class CameraWire:
    """What the wire says a camera is doing (from frames actually sent)."""

    address: int
    moving: bool = False  # a latched movement, autopan or patrol is in progress
    moved: bool = False  # anything that moves the head was sent since start
    relays_on: set[int] = field(default_factory=set)
    last_command: Command | None = None
    last_tag: str = ""
    last_sent_wall: datetime | None = None


#: tags of the guard's own OFFs, kept as the journal's reason for closing an entry
_OFF_REASONS = frozenset({"watchdog", "startup", "shutdown"})

#: how long a watchdog OFF is re-sent if it does not show up as sent (arbiter dropped it)
WATCHDOG_RETRY_S = 1.0

#: an ON whose journal entry is not on disk this long after the ON was due is not sent
ON_JOURNAL_BOUND_S = 0.25


@dataclass(slots=True)
class _PendingOn:
    """An ON waiting for its journal entry, with what its frame needs."""

    key: RelayKey
    command: AuxOn
    outcome: JournaledOn
    offs: int  # OFFs of the relay seen sent when the ON was asked for
    due: float
    lane: Lane
    not_before: float | None
    latest: float | None
    tag: str
    #: decided: sent or refused, by the journal's callback or at its deadline
    claimed: bool = False

    @property
    def deadline(self) -> float:
        return self.due + ON_JOURNAL_BOUND_S


class JournaledOn:
    """What became of one relay ON: handed to the arbiter once journaled, or refused.

    Waited on like the arbiter's :class:`~scheduler.bus.ticket.Ticket` (``wait``,
    ``state``); ``why`` says in words why it did not go out.
    """

    def __init__(self, clock: Clock) -> None:
        self._clock = clock
        self._decided = threading.Event()
        self.ticket: object = None
        self.refused: str | None = None

    def _decide(self, ticket: object, refused: str | None) -> None:
        self.ticket, self.refused = ticket, refused
        self._decided.set()

    @property
    def state(self) -> TicketState:
        if not self._decided.is_set():
            return TicketState.PENDING
        if self.refused is not None:
            return TicketState.DROPPED
        return self.ticket.state if isinstance(self.ticket, Ticket) else TicketState.SENT

    @property
    def why(self) -> str | None:
        if self.refused is not None:
            return self.refused
        if isinstance(self.ticket, Ticket) and self.ticket.reason is not None:
            return self.ticket.reason.value
        return None

    def wait(self, timeout: float | None = None) -> TicketState:
        start = self._clock.monotonic()
        if not self._clock.wait(self._decided, timeout):
            return TicketState.PENDING
        if isinstance(self.ticket, Ticket):
            left = None if timeout is None else timeout - (self._clock.monotonic() - start)
            return self.ticket.wait(left)
        return self.state


class BusGuard:
    """The one path from the engine to one bus: journal, watchdog, wire state.

    ``place`` is the bus's site and line: what it journals is keyed by it, and what it
    switches OFF at start and at shutdown is what the journal shows ON there, never
    what another site's bus of the same name left on its own line.
    """

    def __init__(
        self,
        place: BusPlace,
        sink: FrameSink,
        journal: RelayJournal,
        clock: Clock,
        *,
        max_on_s: Callable[[int, int], float],
        home_preset: Callable[[int], int | None] = lambda _address: None,
        camera_of: Callable[[int], str] = str,
        addresses: list[int] | None = None,
        stop_settle_s: float = 0.0,
        slot_s: float = 0.0,
        unjournaled: Callable[[int, int], bool] = lambda _address, _aux: False,
    ) -> None:
        self.place = place
        self.bus = place.bus
        self._unjournaled = unjournaled  # (address, aux): may switch on unjournaled
        # A stop's repeat goes ``stop_settle_s`` after it; a go-to to the address before
        # then would make the repeat moot (see scheduler.bus.queue), so a shutdown's
        # go-to home waits for the repeats of every stop ahead of it (a slot each).
        self._stop_settle_s = stop_settle_s
        self._slot_s = slot_s
        self._sink = sink
        self._journal = journal
        self._clock = clock
        self._max_on_s = max_on_s
        self._home_preset = home_preset
        self._camera_of = camera_of
        self._lock = threading.RLock()
        self.watchdog = RelayWatchdog()
        self._wire: dict[int, CameraWire] = {a: CameraWire(a) for a in addresses or []}
        self._fired: dict[RelayKey, float] = {}  # watchdog OFFs in flight: when re-sent
        #: OFFs seen sent per relay: an ON journaled after one of them left is not sent
        self._offs_sent: dict[RelayKey, int] = {}
        #: ONs waiting for their journal entry (deferred journals), by id
        self._pending: dict[int, _PendingOn] = {}
        self.on_change: Callable[[], None] = lambda: None
        #: called when a deadline is armed (wakes the :class:`WatchdogThread`)
        self.on_armed: Callable[[], None] = lambda: None

    # sending -----------------------------------------------------------------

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
        """Hand ``command`` to the arbiter; an ON is journaled first (or not sent).

        Returns the arbiter's ticket, or for an ON a :class:`JournaledOn`. Raises if
        the ON cannot be journaled and that is known at once (then nothing is sent).
        """
        if not isinstance(command, AuxOn):
            return self._sink.submit(
                address,
                command,
                lane=lane,
                not_before=not_before,
                latest=latest,
                tag=tag,
                block=block,
            )
        key = RelayKey(self.bus, address, int(command.aux))
        now = self._clock.monotonic()
        due = not_before if not_before is not None and not_before > now else now
        limit = self._limit(key)
        wall = self._clock.now()
        since = wall + timedelta(seconds=due - now)
        with self._lock:
            offs = self._offs_sent.get(key, 0)
        on = _PendingOn(
            key, command, JournaledOn(self._clock), offs, due, lane, not_before, latest, tag
        )
        entry = OnEntry(
            self.place,
            address,
            key.aux,
            since,
            tag,
            self._camera_of(address),
            since + timedelta(seconds=limit),
        )
        if self._unjournaled(address, key.aux):
            # An output the site lets switch on without the journal (lights: a light
            # left on is the benign failure, a dark site is not): it goes at its time,
            # and its entry follows, in order with the OFF, once the database answers.
            if isinstance(self._journal, DeferredJournal):
                self._journal.record_on_later(entry)
            else:
                try:
                    entry.write_to(self._journal)
                except BbvError as err:
                    log.warning(
                        "bus %s: aux %d ON of camera %s sent unjournaled: %s",
                        self.bus,
                        key.aux,
                        entry.camera,
                        _first_line(err),
                    )
            self._arm_planned(on)
            on.outcome._decide(self._submit_on(on), None)
            return on.outcome
        if isinstance(self._journal, DeferredJournal):
            with self._lock:
                self._pending[id(on)] = on
            self.on_armed()  # the watchdog thread refuses it at its deadline if unwritten
            self._journal.record_on_then(
                entry, deadline=on.deadline, then=lambda error: self._after_journal(on, error)
            )
        else:
            # A journal that writes on the caller's thread (tests, tools): its errors,
            # and the arbiter's, are the caller's, and then nothing is sent.
            entry.write_to(self._journal)
            self._arm_planned(on)
            on.outcome._decide(self._submit_on(on), None)
        return on.outcome

    def _arm_planned(self, on: _PendingOn) -> None:
        with self._lock:
            # Armed from the planned send time, tightened when the frame is seen sent.
            self.watchdog.arm(on.key, on.due + self._limit(on.key))
        self.on_armed()

    def _submit_on(self, on: _PendingOn) -> object:
        return self._sink.submit(
            on.key.address,
            on.command,
            lane=on.lane,
            not_before=on.not_before,
            latest=on.latest,
            tag=on.tag,
            block=False,
        )

    def _claim(self, on: _PendingOn) -> bool:
        """Whether this caller decides ``on`` (the journal's callback or its deadline)."""
        with self._lock:
            self._pending.pop(id(on), None)
            if on.claimed:
                return False
            on.claimed = True
            return True

    def _after_journal(self, on: _PendingOn, error: BaseException | None) -> None:
        """The ON's entry is written (or not), on the writer's thread: send it, or say why not."""
        if not self._claim(on):
            if error is None:
                self._close_unsent(on.key)  # refused at its deadline; the entry came late
            return
        late = self._clock.monotonic() - on.due
        refused: str | None = None
        with self._lock:
            off_left = self._offs_sent.get(on.key, 0) != on.offs
        if error is not None:
            refused = f"the relay journal could not record it ({_first_line(error)})"
        elif late > ON_JOURNAL_BOUND_S:
            refused = (
                f"the relay journal took {late:.2f} s to record it "
                f"(an ON is sent within {ON_JOURNAL_BOUND_S:g} s of its time or not at all)"
            )
        elif off_left:
            refused = "its OFF has been sent meanwhile"
        else:
            self._arm_planned(on)
            try:
                ticket = self._submit_on(on)
            except BbvError as err:
                refused = f"the bus did not take it ({_first_line(err)})"
            else:
                on.outcome._decide(ticket, None)
                return
        self._refuse(on, refused)
        self._close_unsent(on.key)

    def _refuse(self, on: _PendingOn, why: str) -> None:
        key = on.key
        log.error(
            "bus %s: aux %d ON of camera %s not sent: %s",
            self.bus,
            key.aux,
            self._camera_of(key.address),
            why,
        )
        on.outcome._decide(None, why)

    def _expire_pending(self, now: float) -> None:
        """Refuse the ONs whose journal entry is still not on disk at their deadline:
        said when it happens, not when a frozen database answers at last."""
        with self._lock:
            over = [on for on in self._pending.values() if on.deadline <= now]
        for on in over:
            if self._claim(on):
                self._refuse(
                    on,
                    f"the relay journal has not recorded it {ON_JOURNAL_BOUND_S:g} s after "
                    "its time (the database is not answering)",
                )

    def _close_unsent(self, key: RelayKey) -> None:
        """Close the entry of an ON that was not sent, unless the relay is on anyway."""
        with self._lock:
            wire = self._wire.get(key.address)
            on = wire is not None and key.aux in wire.relays_on
            if on or self.watchdog.deadline(key) is not None:
                return  # on from an earlier ON, or one still queued: that entry stands
        # Whether or not the entry reached the disk: closing a closed one is harmless.
        try:
            self._journal.record_off(
                self.place, key.address, key.aux, at=self._clock.now(), reason="not sent"
            )
        except Exception:
            log.warning(
                "bus %s: could not close the entry of an unsent ON", self.bus, exc_info=True
            )

    def _limit(self, key: RelayKey) -> float:
        return float(self._max_on_s(key.address, key.aux))

    # what reached the wire -----------------------------------------------------

    def on_sent(self, address: int, command: Command, tag: str = "") -> None:
        """Listener for frames that left: keeps wire state, watchdog and journal true."""
        now = self._clock.monotonic()
        armed = False
        with self._lock:
            wire = self._wire.setdefault(address, CameraWire(address))
            wire.last_command = command
            wire.last_tag = tag
            wire.last_sent_wall = self._clock.now()
            if isinstance(command, AuxOn):
                key = RelayKey(self.bus, address, int(command.aux))
                wire.relays_on.add(int(command.aux))
                self.watchdog.arm(key, now + self._limit(key))
                armed = True
            elif isinstance(command, AuxOff):
                key = RelayKey(self.bus, address, int(command.aux))
                wire.relays_on.discard(int(command.aux))
                self.watchdog.disarm(key)
                self._fired.pop(key, None)
                self._offs_sent[key] = self._offs_sent.get(key, 0) + 1
            elif isinstance(command, Stop):
                wire.moving = False
            elif command.latches_motion:
                wire.moving = wire.moved = True
            elif isinstance(command, GotoPreset):
                wire.moving = False
                wire.moved = True
        if armed:
            self.on_armed()
        if isinstance(command, AuxOff):
            try:
                reason = tag if tag in _OFF_REASONS else "off"
                self._journal.record_off(
                    self.place, address, int(command.aux), at=self._clock.now(), reason=reason
                )
            except Exception:
                # The entry stays open: the next start switches it OFF again, harmlessly.
                log.warning(
                    "bus %s: could not journal aux %d OFF of camera %d",
                    self.bus,
                    command.aux,
                    address,
                    exc_info=True,
                )
        self.on_change()

    def wire(self, address: int) -> CameraWire:
        with self._lock:
            wire = self._wire.setdefault(address, CameraWire(address))
            return CameraWire(
                address,
                wire.moving,
                wire.moved,
                set(wire.relays_on),
                wire.last_command,
                wire.last_tag,
                wire.last_sent_wall,
            )

    # watchdog ------------------------------------------------------------------

    def next_deadline(self) -> float | None:
        with self._lock:
            deadlines = [d for k, d in self.watchdog._deadlines.items() if k not in self._fired]
            deadlines += list(self._fired.values())
            deadlines += [on.deadline for on in self._pending.values()]
            return min(deadlines, default=None)

    def check_watchdog(self) -> list[RelayKey]:
        """Send the OFF (SAFETY lane) of every relay past its limit; the keys fired.
        ONs still waiting for their journal entry past their deadline are refused too."""
        now = self._clock.monotonic()
        if self._pending:
            self._expire_pending(now)
        fired = []
        with self._lock:
            for key in self.watchdog.due(now):
                retry = self._fired.get(key)
                if retry is not None and retry > now:
                    continue
                self._fired[key] = now + WATCHDOG_RETRY_S
                fired.append(key)
        for key in fired:
            log.warning(
                "bus %s: watchdog: aux %d of camera %d on past its limit, switching OFF",
                self.bus,
                key.aux,
                key.address,
            )
            self._sink.submit(key.address, AuxOff(key.aux), lane=Lane.SAFETY, tag="watchdog")
        return fired

    # start and stop ------------------------------------------------------------

    def startup_off(self) -> list[OpenRelay]:
        """Switch OFF every relay the journal shows ON at this bus's place (its site's,
        on its line); the entries acted on.

        Called before anything else is submitted to the bus, so these OFFs are the
        first frames on the line.
        """
        entries = list(self._journal.open_entries(self.place))
        for entry in entries:
            log.warning(
                "bus %s: journal shows aux %d of camera %d ON since %s (%s): switching OFF",
                self.bus,
                entry.aux,
                entry.address,
                entry.since.isoformat(timespec="seconds"),
                entry.tag or "unknown",
            )
            self._arm_off(RelayKey(self.bus, entry.address, entry.aux))
            self._sink.submit(entry.address, AuxOff(entry.aux), lane=Lane.SAFETY, tag="startup")
        return entries

    def startup_stop(self, addresses: list[int]) -> None:
        """Stop every camera: a process that died may have left one moving (motion is latched)."""
        for address in sorted(addresses):
            self._sink.submit(address, Stop(), lane=Lane.SAFETY, tag="startup")

    def _arm_off(self, key: RelayKey) -> None:
        # An OFF we send must be seen sent; arming makes the watchdog re-send it if not.
        with self._lock:
            self.watchdog.arm(key, self._clock.monotonic() + WATCHDOG_RETRY_S)
        self.on_armed()

    def shutdown(self, addresses: list[int] | None = None) -> list[tuple[int, Command]]:
        """Stop, OFF and home everything; the frames submitted (all SAFETY lane).

        ``addresses`` are the bus's configured cameras: each gets a stop if it moved
        since start (the others were stopped at start) and its home preset if it has
        one; every relay known or journaled ON gets an OFF.
        """
        with self._lock:
            known = set(addresses or []) | set(self._wire)
            wires = {a: self.wire(a) for a in known}
            relays = {(k.address, k.aux) for k in self.watchdog.armed()}
        try:
            relays |= {(e.address, e.aux) for e in self._journal.open_entries(self.place)}
        except BbvError as err:
            # The stops and OFFs matter more than the journal: go on with what this
            # engine switched on itself (what the last one left on went OFF at start).
            log.error("bus %s: shutdown without the relay journal: %s", self.bus, err)
        for address, wire in wires.items():
            relays |= {(address, aux) for aux in wire.relays_on}
        frames: list[tuple[int, Command]] = []
        for address in sorted(a for a, w in wires.items() if w.moving or w.moved):
            frames.append((address, Stop()))
        frames.extend((address, AuxOff(aux)) for address, aux in sorted(relays))
        for address, command in frames:
            self._sink.submit(address, command, lane=Lane.SAFETY, tag="shutdown")
        # The homes after every stop and its repeat: each stop goes out twice, like
        # every other stop, rather than once with its repeat cancelled by the go-to.
        homes_at = self._clock.monotonic() + self._stop_settle_s + len(frames) * self._slot_s
        homes = [(a, self._home_preset(a)) for a in sorted(wires)]
        for address, home in homes:
            if home is not None:
                frames.append((address, GotoPreset(home)))
                self._sink.submit(
                    address,
                    GotoPreset(home),
                    lane=Lane.SAFETY,
                    not_before=homes_at,
                    tag="shutdown",
                )
        return frames


#: the watchdog thread looks at least this often whether its bus is still open
_WATCHDOG_IDLE_S = 1.0


class WatchdogThread:
    """Runs one guard's watchdog on a thread of its own.

    The engine's thread may be busy or stuck (a slow database write, a long reload);
    a wash must still go OFF when its limit runs out. The thread sleeps until the
    guard's next deadline (woken early when a relay is armed), sends the OFFs that are
    due and goes back to sleep; it ends when its bus's port is closed for good
    (``alive`` turns False) or at :meth:`stop`. It takes no lock but the guard's.
    """

    def __init__(
        self,
        guard: BusGuard,
        clock: Clock,
        *,
        alive: Callable[[], bool] = lambda: True,
        active: Callable[[], bool] = lambda: True,
    ) -> None:
        self._guard = guard
        self._clock = clock
        self._alive = alive
        self._active = active  # False while the bus is fenced: its port is closed
        self._wake = threading.Event()
        self._halt = threading.Event()
        self._thread = threading.Thread(
            target=self._run, name=f"bbv-watchdog-{guard.bus}", daemon=True
        )
        guard.on_armed = self._wake.set

    def start(self) -> WatchdogThread:
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._halt.set()
        self._wake.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def join(self, timeout: float) -> None:
        """Wait for the thread to end by itself (its bus closed)."""
        self._thread.join(timeout)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        guard, clock = self._guard, self._clock
        while not self._halt.is_set() and self._alive():
            self._wake.clear()
            active = self._active()
            if active:
                try:
                    guard.check_watchdog()
                except Exception:
                    log.exception("bus %s: watchdog check failed", guard.bus)
            deadline = guard.next_deadline() if active else None
            timeout = _WATCHDOG_IDLE_S
            if deadline is not None:
                timeout = min(timeout, max(0.0, deadline - clock.monotonic()))
            clock.wait(self._wake, timeout)
