"""What an arbiter tells its listeners: frames sent, frames dropped, the port's state.

Listeners are plain callables taking one :data:`BusEvent`. They run on the thread that
writes the line: the arbiter's own, or the shared pacer's for a software-paced local
port, where a slow listener holds up every line that pacer steps (or inside ``pump()``
when a test drives the arbiter by hand); one at a time, in the order things happened;
a listener that raises is logged and ignored.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime

from scheduler.bus.lanes import Lane
from scheduler.protocol import Command, Frame


class PortState(enum.Enum):
    CLOSED = "closed"  # not started yet, or closed
    OPEN = "open"  # frames are going out
    LOST = "lost"  # the port vanished; reopening with back-off


class DropReason(enum.Enum):
    LATE = "late"  # it could not leave before its latest deadline
    SUPERSEDED = "superseded"  # a newer command of the same kind replaced it
    WITHDRAWN = "withdrawn"  # a repeat made moot by a newer frame to the address
    CANCELLED = "cancelled"  # removed by cancel()
    CLOSED = "closed"  # still queued when the arbiter closed


class LatePolicy(enum.Enum):
    """What to do with a frame that can no longer leave before its ``latest`` deadline."""

    DROP = "drop"  # drop it and report a DroppedFrame
    SEND_LATE = "send-late"  # send it at its paced slot anyway, marked late


@dataclass(frozen=True, slots=True)
class SentFrame:
    """A frame that went out. ``lateness`` is start minus the item's not-before time."""

    at_monotonic: float
    wall: datetime
    address: int
    command: Command
    frame: Frame
    lane: Lane
    tag: str | None
    lateness: float
    copy: int = 1  # 1 for the original, 2.. for redundant repeats
    late: bool = False  # sent after its latest deadline (LatePolicy.SEND_LATE)


@dataclass(frozen=True, slots=True)
class DroppedFrame:
    """A queued frame that will never go out, and why."""

    at_monotonic: float
    wall: datetime
    address: int
    command: Command
    lane: Lane
    tag: str | None
    reason: DropReason
    copy: int = 1


@dataclass(frozen=True, slots=True)
class PortEvent:
    """The port changed state, or another attempt to reopen it failed."""

    at_monotonic: float
    wall: datetime
    url: str
    state: PortState
    error: str | None = None
    attempt: int = 0  # reopen attempts since the loss
    retry_at: float | None = None  # monotonic time of the next attempt while LOST


BusEvent = SentFrame | DroppedFrame | PortEvent
Listener = Callable[[BusEvent], None]
