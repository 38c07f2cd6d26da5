"""A handle on one submitted command: wait for it to reach the wire, or learn why not."""

from __future__ import annotations

import enum
import threading

from scheduler.bus.events import DropReason
from scheduler.bus.lanes import Lane
from scheduler.clock import Clock
from scheduler.protocol import Command, Frame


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
        self._done = threading.Event()
        self._outstanding = 0
        self.state = TicketState.PENDING
        self.reason: DropReason | None = None
        #: Monotonic start times of the copies that went out, in order.
        self.sent_at: list[float] = []

    @property
    def done(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout: float | None = None) -> TicketState:
        """Block until resolved or ``timeout`` passes; the state either way."""
        self._clock.wait(self._done, timeout)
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
            self._done.set()
