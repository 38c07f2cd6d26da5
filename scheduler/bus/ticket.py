"""A handle on one submitted command: wait for it to reach the wire, or learn why not."""

from __future__ import annotations

import enum
import threading

from scheduler.bus.events import DropReason
from scheduler.bus.lanes import Lane
from scheduler.clock import Clock
from scheduler.protocol import Command, Frame

# Guards the lazy creation of a ticket's event (two waiters must share one).
_EVENT_LOCK = threading.Lock()


class TicketState(enum.Enum):
    PENDING = "pending"  # queued, or a repeat is still to go
    SENT = "sent"  # at least one copy went out, and none is left to go
    DROPPED = "dropped"  # nothing went out; ``reason`` says why


class Ticket:
    """Returned by ``BusArbiter.submit``; resolved by the arbiter, waited on by anyone."""

    def __init__(
        self,
        address: int,
        command: Command,
        frame: Frame,
        *,
        lane: Lane,
        tag: str | None,
        clock: Clock,
    ) -> None:
        self.address, self.command, self.frame = address, command, frame
        self.lane, self.tag = lane, tag
        self._clock = clock
        # Made only when someone waits: most tickets are never waited on, and an Event
        # (a Condition and its lock) was ~7 us of a submission's ~24 us.
        self._event: threading.Event | None = None
        self._resolved = False
        self._outstanding = 0
        self.state = TicketState.PENDING
        self.reason: DropReason | None = None
        #: Monotonic start times of the copies that went out, in order.
        self.sent_at: list[float] = []

    @property
    def done(self) -> bool:
        return self._resolved

    def wait(self, timeout: float | None = None) -> TicketState:
        """Block until resolved or ``timeout`` passes; the state either way."""
        if self._resolved:
            return self.state
        with _EVENT_LOCK:
            if self._event is None:
                self._event = threading.Event()
            event = self._event
        # The arbiter marks the ticket resolved before it looks for an event to set: an
        # event made after that look is set here instead.
        if self._resolved:
            event.set()
        self._clock.wait(event, timeout)
        return self.state

    def __repr__(self) -> str:
        return f"<Ticket {self.address} {self.command.kind} {self.state.value}>"

    # The arbiter's side. Called with the arbiter's lock held.

    def _add_copy(self) -> None:
        self._outstanding += 1

    def _copy_sent(self, at: float) -> None:
        self.sent_at.append(at)
        self._copy_gone()

    def _copy_dropped(self, reason: DropReason) -> None:
        if not self.sent_at:
            self.reason = reason
        self._copy_gone()

    def _copy_gone(self) -> None:
        self._outstanding -= 1
        if self._outstanding <= 0:
            self.state = TicketState.SENT if self.sent_at else TicketState.DROPPED
            self._resolved = True
            event = self._event
            if event is not None:
                event.set()
