"""The arbiter's decisions, with no thread, lock, clock or port: a deterministic core.

:class:`BusCore` is driven step by step. ``next_action(now)`` answers "send this frame"
or "wait until T" (None: until something is submitted); after the write, ``commit``
books it. Every instant comes in as an argument, so tests drive it on a fake clock and
the thread in :mod:`scheduler.bus.arbiter` is a thin loop around it. Given a decision
window, ``next_action`` chooses a frame that may start within it, to be written at
``Send.at``; ``preempted`` says whether a more urgent frame has been queued since.

Choosing the next frame: among the frames that are ready (not-before reached and the
address's minimum gap passed), the most urgent lane wins, then the earliest deadline,
then submission order. The line is never idle while a ready frame waits, and a stop in
the safety lane waits behind at most the frame already on the wire. One exception to
lane order: a scheduled frame that is due and was just passed over for a more urgent
frame is not passed over again for a manual frame that was already waiting then. A
burst of operator or alarm commands (four alarms firing at once) then costs a tour
frame one slot instead of the whole burst, while a manual frame that comes on its own
still goes first, and stops are never held back. Pacing is :mod:`scheduler.bus.pacing`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from datetime import datetime
from typing import NamedTuple

from scheduler.bus import pacing
from scheduler.bus.events import (
    BusEvent,
    DroppedFrame,
    DropReason,
    LatePolicy,
    PortState,
    SentFrame,
)
from scheduler.bus.lanes import Lane
from scheduler.bus.queue import (
    FrameQueue,
    Key,
    QueuedFrame,
    coalescing_group,
    conflict_key,
    order_key,
)
from scheduler.bus.stats import BusStats, StatsRecorder
from scheduler.bus.ticket import Ticket
from scheduler.bus.waker import Pacing
from scheduler.clock import Clock
from scheduler.errors import BusError, LineFormatError
from scheduler.protocol import Command, Frame, encode

# Float instants (a fake clock's advance_to, sums of slots) can land a hair short of a
# deadline; anything within this counts as reached, so a step never waits for nothing.
EPSILON = 1e-9
DEFAULT_REDUNDANCY = pacing.DEFAULT_REDUNDANCY
DEFAULT_REPEAT_GAP = pacing.DEFAULT_REPEAT_GAP
DEFAULT_CAPACITY = 256
_LANES = tuple(Lane)  # iterating the enum class itself costs a generator per step


# Send and Wait are made once or twice a frame: named tuples, which cost a third of a
# frozen dataclass to make.
class Send(NamedTuple):
    """Put ``item`` on the wire, not before ``at`` (the soonest it may start: past
    unless the step decided ahead); ``planned`` is the start the schedule booked,
    ``target`` when the frame should start (past when the step came late), ``rank``
    the lane it was chosen in and ``mark`` the submissions seen when it was chosen
    (see :meth:`BusCore.preempted`)."""

    item: QueuedFrame
    planned: float
    at: float = -math.inf
    target: float = -math.inf
    rank: int = 0
    mark: int = 0


class Wait(NamedTuple):
    """Nothing to send before ``until`` (monotonic seconds; None: until a submission).

    ``target`` is when the next frame should start (its slot, or its own time on an
    idle line; None when nothing is queued): it may start a tolerance before, never
    before the spacing floor, and a step run up to the decision window before it
    sends it. ``until`` also covers a queued frame's deadline, when it is dropped."""

    until: float | None
    target: float | None = None


Action = Send | Wait


def _earliest(*times: float | None) -> float | None:
    finite = [t for t in times if t is not None and not math.isinf(t)]
    return min(finite) if finite else None


#: the wall-clock time, or how to read it: reading it costs microseconds, and most steps
#: and submissions drop nothing and need none
Wall = datetime | Callable[[], datetime]


def _wall(wall: Wall) -> datetime:
    return wall if isinstance(wall, datetime) else wall()


_Encoded = tuple[Frame, bytes, Key | None, Key | None, Key | None]
_ENCODINGS_MAX = 4096  # distinct (address, command) pairs kept; a site uses a few hundred


def _encode(address: int, command: Command) -> _Encoded:
    frame = encode(address, command)
    return (
        frame,
        frame.to_bytes(),
        coalescing_group(address, command),
        order_key(address, command),
        conflict_key(address, command),
    )


class BusCore:
    """Queue, pacing state, redundancy, late policy and statistics of one line."""

    def __init__(
        self,
        fmt: pacing.LineFormat,
        *,
        extra_gap: float = 0.0,
        address_gap: float = 0.0,
        slack: float = pacing.DEFAULT_SLACK,
        capacity: int = DEFAULT_CAPACITY,
        redundancy: Mapping[str, int] | None = None,
        repeat_gap: float = DEFAULT_REPEAT_GAP,
        late_policy: LatePolicy = LatePolicy.DROP,
        stats_window: float = 10.0,
    ) -> None:
        self.fmt = fmt
        self.slot = pacing.slot_time(fmt, extra_gap)
        for name, value in (("address gap", address_gap), ("repeat gap", repeat_gap)):
            if not math.isfinite(value) or value < 0:
                raise LineFormatError(f"{name} must be 0 or more seconds, got {value}")
        if not 0.0 <= slack < 0.5:
            raise LineFormatError(f"slack must be 0 to 0.5 of a frame time, got {slack}")
        self.redundancy = dict(DEFAULT_REDUNDANCY if redundancy is None else redundancy)
        for kind, copies in self.redundancy.items():
            if isinstance(copies, bool) or not isinstance(copies, int) or not 1 <= copies <= 10:
                raise BusError(f"redundancy for {kind!r} must be 1-10 copies, got {copies!r}")
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise BusError(f"queue capacity must be at least 1 per lane, got {capacity!r}")
        self.address_gap = address_gap
        self.repeat_gap = repeat_gap
        self.slack = slack
        self.tolerance = slack * self.slot
        self.late_policy = late_policy
        self.queue = FrameQueue(capacity)
        self.stats = StatsRecorder(fmt.frame_time(), self.slot, stats_window)
        self._due: float | None = None
        self._last_start: float | None = None
        self._address_last: dict[int, float] = {}
        # The last slot went to a more urgent lane while a scheduled frame was due: the
        # last submission then (manual frames up to it yield to that frame), else 0.
        self._passed_over_upto = 0
        self._seq = 0
        self._events: list[BusEvent] = []
        # Relay chains change only when an aux frame is queued or leaves; rebuilding them
        # every step was ~10% of a saturated bus's samples. Keyed by the queue's version.
        self._chains_at = -1
        self._chains: tuple[dict[int, tuple[Lane, QueuedFrame]], set[int]] = ({}, set())
        # Submissions counted as they are queued, and per lane the count at its latest:
        # a frame chosen ahead of its start is put back if a more urgent one came since.
        self._enqueued = 0
        self._lane_mark = [0] * len(_LANES)
        self._encodings: dict[tuple[int, Command], _Encoded] = {}

    # Submission -----------------------------------------------------------------

    def make_item(
        self,
        address: int,
        command: Command,
        *,
        lane: Lane,
        not_before: float,
        latest: float | None,
        tag: str | None,
        clock: Clock,
        coalesce: bool = True,
        copies: int | None = None,
    ) -> QueuedFrame:
        """A queue entry (with its ticket) for one submission; raises on bad values."""
        frame, data, group, order, conflict = self._encoded(address, command)
        if latest is not None and latest < not_before:
            raise BusError(f"latest deadline {latest:.3f} is before not-before {not_before:.3f}")
        count = self.redundancy.get(command.kind, 1) if copies is None else copies
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 10:
            raise BusError(f"copies must be 1-10, got {count!r}")
        ticket = Ticket(address, command, frame, lane=lane, tag=tag, clock=clock)
        self._seq += 1
        return QueuedFrame(
            seq=self._seq,
            origin=self._seq,
            address=address,
            command=command,
            frame=frame,
            data=data,
            lane=lane if type(lane) is Lane else Lane(lane),
            not_before=not_before,
            latest=latest,
            tag=tag,
            ticket=ticket,
            copies=count,
            coalesce=coalesce,
            group=group,
            order=order,
            conflict=conflict,
        )

    def _encoded(self, address: int, command: Command) -> _Encoded:
        """The frame, its bytes and its queue keys, made once per address and command
        (encoding and validating a frame was a fifth of a submission)."""
        try:
            cached = self._encodings.get((address, command))
        except TypeError:  # a command with an unhashable field: made every time
            return _encode(address, command)
        if cached is None:
            if len(self._encodings) >= _ENCODINGS_MAX:
                self._encodings.clear()
            cached = self._encodings[(address, command)] = _encode(address, command)
        return cached

    def admits(self, item: QueuedFrame, now: float) -> bool:
        """Room in the item's lane, or an older frame it would replace."""
        return self.queue.has_room(item.lane) or bool(self.queue.replaceable_by(item, now))

    def enqueue(self, item: QueuedFrame, now: float, wall: Wall) -> None:
        """Queue ``item``, replacing what it supersedes. Capacity is the caller's check."""
        for old in self.queue.replaceable_by(item, now):
            self._drop(old, DropReason.SUPERSEDED, now, _wall(wall))
        item.ticket._add_copy()
        self.queue.add(item)
        self._enqueued += 1
        self._lane_mark[item.lane] = self._enqueued

    def cancel(self, match: Callable[[QueuedFrame], bool], now: float, wall: datetime) -> int:
        """Drop every queued frame ``match`` accepts; how many were dropped."""
        doomed = [item for item in self.queue if match(item)]
        for item in doomed:
            self._drop(item, DropReason.CANCELLED, now, wall)
        return len(doomed)

    def drop_all(self, reason: DropReason, now: float, wall: datetime) -> int:
        """Drop everything queued (closing); how many frames were dropped."""
        doomed = list(self.queue)
        for item in doomed:
            self._drop(item, reason, now, wall)
        return len(doomed)

    # The step ----------------------------------------------------------------------

    def next_action(self, now: float, wall: Wall, window: float = 0.0) -> Action:
        """What to do at ``now``: a frame to send, or how long nothing can happen.

        With a ``window``, a frame that may start within that many seconds is chosen
        now, to be written at ``Send.at`` (the caller waits until then): the decision
        takes time, the write should not."""
        expiry = self.expire(now, wall)
        if not len(self.queue):
            return Wait(None)
        line = pacing.next_slot(self._due, self._last_start, self.slot, self.slack)
        horizon = now + window
        if line.earliest > horizon + EPSILON:
            return Wait(_earliest(line.target, expiry), _earliest(line.target))
        reach = horizon + self.tolerance + EPSILON
        self.queue.release(reach)
        promoted, blocked = self._relay_chains()
        best: tuple[tuple[int, float, int], QueuedFrame, float] | None = None
        due_tour: tuple[tuple[int, float, int], QueuedFrame, float] | None = None
        soonest = math.inf
        for lane in _LANES:
            for item in self.queue.ready(lane):
                if id(item) in blocked:
                    continue
                free = pacing.address_free(self._address_last.get(item.address), self.address_gap)
                if free > reach:
                    soonest = min(soonest, free)
                    continue
                lifted = promoted.get(id(item))
                key = (int(lifted[0] if lifted else lane), item.deadline, item.seq)
                candidate = (key, item, pacing.ready_time(item.not_before, free))
                if best is None or key < best[0]:
                    best = candidate
                if key[0] == Lane.SCHEDULED and item.not_before <= horizon + EPSILON:
                    due_tour = candidate
                break  # the ready list is in EDF order: the rest of this lane can wait
        # A relay's first frame lifted to a more urgent lane competes there too, even if
        # its own lane's scan stopped before reaching it.
        for lane, head in promoted.values():
            if not head.released:
                continue
            free = pacing.address_free(self._address_last.get(head.address), self.address_gap)
            key = (int(lane), head.deadline, head.seq)
            if free <= reach and (best is None or key < best[0]):
                best = (key, head, pacing.ready_time(head.not_before, free))
        if best is not None and due_tour is not None:
            if best[0][0] == Lane.MANUAL and best[1].seq <= self._passed_over_upto:
                best = due_tour
            self._passed_over_upto = self._seq if best[0][0] < Lane.SCHEDULED else 0
        elif best is not None:
            self._passed_over_upto = 0
        if best is not None:
            key, item, ready = best
            self.queue.remove(item)
            soonest = max(line.earliest, ready - self.tolerance)
            begins = soonest if soonest > now + EPSILON else now
            planned = pacing.planned_start(self._due, ready, begins, self.tolerance, self.slot)
            return Send(item, planned, soonest, max(line.target, ready), key[0], self._enqueued)
        pending = self.queue.next_not_before()
        if pending is not None:
            soonest = min(soonest, pending)
        target = max(line.target, soonest)
        return Wait(_earliest(target, expiry), _earliest(target))

    def preempted(self, send: Send) -> bool:
        """Whether a frame of a more urgent lane than ``send``'s was queued since it was
        chosen: a frame chosen ahead of its start then goes back (with ``requeue``), so
        that a stop still waits behind at most the frame on the wire."""
        marks = self._lane_mark
        return any(marks[rank] > send.mark for rank in range(send.rank))

    def next_wait(self) -> Wait:
        """The wait after a frame was booked (``commit``): the spacing floor keeps the
        next one at least (1 - slack) slots off, so nothing can go at once and nothing
        has expired since the step that chose it."""
        if not len(self.queue):
            return Wait(None)
        line = pacing.next_slot(self._due, self._last_start, self.slot, self.slack)
        expiry = None
        if self.late_policy is LatePolicy.DROP:
            deadline = self.queue.next_deadline()
            expiry = None if deadline is None else deadline + 2 * EPSILON
        return Wait(_earliest(line.target, expiry), _earliest(line.target))

    def soonest_start(self, item: QueuedFrame, now: float) -> float:
        """A lower bound of when ``item`` could start (relay order aside)."""
        line = pacing.next_slot(self._due, self._last_start, self.slot, self.slack)
        free = pacing.address_free(self._address_last.get(item.address), self.address_gap)
        return max(now, line.earliest, item.not_before - self.tolerance, free - self.tolerance)

    def commit(self, send: Send, began: float, ended: float, wall: datetime) -> SentFrame:
        """Book a frame that went out: the write began at ``began`` and returned at ``ended``."""
        item = send.item
        start = pacing.effective_start(began, ended, self.tolerance)
        self._due = pacing.next_due(send.planned, start, self.slot)
        self._last_start = start
        self._address_last[item.address] = start
        for moot in self.queue.moot_repeats(item):
            self._drop(moot, DropReason.WITHDRAWN, ended, wall)
        if item.copy < item.copies:
            self._seq += 1
            repeat = dataclasses.replace(
                item,
                seq=self._seq,
                copy=item.copy + 1,
                not_before=start + self.repeat_gap,
                latest=None,
            )
            item.ticket._add_copy()
            self.queue.add(repeat)
        late = item.latest is not None and start > item.latest + EPSILON
        item.ticket._copy_sent(start)
        lateness = start - item.not_before
        self.stats.sent(
            start,
            nbytes=len(item.data),
            lateness=lateness,
            address=item.address,
            wall=wall,
            command=item.command,
            frame=item.frame,
            late=late,
        )
        event = SentFrame(
            at_monotonic=start,
            wall=wall,
            address=item.address,
            command=item.command,
            frame=item.frame,
            lane=item.lane,
            tag=item.tag,
            lateness=lateness,
            copy=item.copy,
            late=late,
        )
        self._events.append(event)
        return event

    def requeue(self, item: QueuedFrame) -> None:
        """Put back a frame whose write failed (the port went away under it)."""
        self.queue.add(item)

    # Reporting ---------------------------------------------------------------------

    def note(self, event: BusEvent) -> None:
        """Add an event from the arbiter (the port's state) to the ordered stream."""
        self._events.append(event)

    def take_events(self) -> list[BusEvent]:
        events, self._events = self._events, []
        return events

    def snapshot(
        self, now: float, url: str, state: PortState, pacing: Pacing = Pacing.SOFTWARE
    ) -> BusStats:
        return self.stats.snapshot(now, url, state, self.queue.depths(), pacing)

    # Internals -----------------------------------------------------------------------

    def expire(self, now: float, wall: Wall) -> float | None:
        """Drop frames past their latest deadline (policy DROP); the next such deadline."""
        if self.late_policy is not LatePolicy.DROP:
            return None
        for item in self.queue.past_deadline(now - EPSILON):
            self._drop(item, DropReason.LATE, now, _wall(wall))
        deadline = self.queue.next_deadline()
        # Wake just after it: at the deadline itself the frame may still lawfully go.
        return None if deadline is None else deadline + 2 * EPSILON

    def _relay_chains(self) -> tuple[dict[int, tuple[Lane, QueuedFrame]], set[int]]:
        """Per relay, only the first frame may go; it takes the most urgent lane behind it."""
        version = self.queue.chains_version
        if version == self._chains_at:
            return self._chains
        promoted: dict[int, tuple[Lane, QueuedFrame]] = {}
        blocked: set[int] = set()
        for chain in self.queue.relay_chains():
            head = chain[0]
            lane = min(q.lane for q in chain)
            if lane < head.lane:
                promoted[id(head)] = (lane, head)
            blocked.update(id(q) for q in chain[1:])
        self._chains_at, self._chains = version, (promoted, blocked)
        return promoted, blocked

    def _drop(self, item: QueuedFrame, reason: DropReason, now: float, wall: datetime) -> None:
        self.queue.remove(item)
        item.ticket._copy_dropped(reason)
        self.stats.dropped(reason)
        self._events.append(
            DroppedFrame(
                at_monotonic=now,
                wall=wall,
                address=item.address,
                command=item.command,
                lane=item.lane,
                tag=item.tag,
                reason=reason,
                copy=item.copy,
            )
        )
