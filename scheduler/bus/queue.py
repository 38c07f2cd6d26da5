"""The arbiter's queue: one list per priority lane, and the rules that relate frames.

Pure data, no lock and no clock: :mod:`scheduler.bus.core` holds it under the
arbiter's lock and passes ``now`` in. Three relations between queued frames:

* **coalescing group** ``("movement", address)`` for Move/Stop and ``("goto", address)``
  for GotoPreset: a newer frame replaces a queued older one of its group in the same
  lane, as long as the newer one is due no later (replacing a go-to booked for 10:00
  by one booked for 10:05 would lose the 10:00 step);
* **order key** ``("aux", address, relay)``: ON/OFF frames of one relay are never merged
  and always leave in the order they were meant for (not-before, then submission),
  whatever their lanes; the first of a chain inherits the most urgent lane behind it,
  so a watchdog OFF is not held back by the ON it must follow;
* **conflict key** ``("motion", address)`` for every command that moves the head, and
  the relay's order key for aux: a redundant repeat is withdrawn once a newer frame of
  its family has gone out (re-sending an old stop after a new move would stop the head
  an operator has just moved).
"""

from __future__ import annotations

import bisect
import heapq
from collections.abc import Iterator
from dataclasses import dataclass, field

from scheduler.bus.lanes import Lane
from scheduler.bus.ticket import Ticket
from scheduler.protocol import (
    Autopan,
    AuxOff,
    AuxOn,
    Command,
    Frame,
    GotoPreset,
    Move,
    RunPatrol,
    Stop,
)

Key = tuple[str, int] | tuple[str, int, int]


def coalescing_group(address: int, command: Command) -> Key | None:
    """The group within which a newer frame may replace an older queued one."""
    if isinstance(command, Move | Stop):
        return ("movement", address)
    if isinstance(command, GotoPreset):
        return ("goto", address)
    return None


def order_key(address: int, command: Command) -> Key | None:
    """Frames sharing this key are never merged nor reordered."""
    if isinstance(command, AuxOn | AuxOff):
        return ("aux", address, int(command.aux))
    return None


def conflict_key(address: int, command: Command) -> Key | None:
    """Frames of one family: a newer one sent makes older repeats moot."""
    if isinstance(command, Move | Stop | GotoPreset | Autopan | RunPatrol):
        return ("motion", address)
    return order_key(address, command)


@dataclass(eq=False, slots=True)
class QueuedFrame:
    """One frame waiting for the line (``copy`` > 1 for a redundant repeat)."""

    seq: int  # queue order, for ties
    origin: int  # the submission's sequence number, shared by its repeats
    address: int
    command: Command
    frame: Frame
    data: bytes
    lane: Lane
    not_before: float
    latest: float | None
    tag: str | None
    ticket: Ticket
    copy: int = 1
    copies: int = 1
    coalesce: bool = True
    group: Key | None = None
    order: Key | None = None
    conflict: Key | None = None
    queued: bool = field(default=False, init=False)  # in the queue now
    released: bool = field(default=False, init=False)  # in its lane's ready list
    generation: int = field(default=0, init=False)  # bumped on each add: stale heap entries
    #: the EDF key: the latest deadline, or the not-before time when there is none (a
    #: field, not a property: it is read a dozen times a frame)
    deadline: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        self.deadline = self.not_before if self.latest is None else self.latest

    @property
    def sort_key(self) -> tuple[float, int]:
        return (self.deadline, self.seq)

    @property
    def order_rank(self) -> tuple[float, int, int]:
        return (self.not_before, self.origin, self.copy)


# Heap entries: (time, seq, generation, item). An entry is live while its item is queued
# under the same generation; a frame re-queued after a failed write gets fresh entries.
_Entry = tuple[float, int, int, QueuedFrame]


def _live(entry: _Entry) -> bool:
    return entry[3].queued and entry[3].generation == entry[2]


class FrameQueue:
    """Queued frames per lane, with the indexes that keep each step cheap.

    A frame waits in its lane's *pending* heap (by not-before) until ``release`` moves
    it to the lane's *ready* list, sorted by deadline then submission: the first frame
    of a ready list that its address allows is that lane's pick. Removal from a heap is
    lazy (the ``queued`` flag), so every operation is logarithmic or close to it.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"queue capacity must be at least 1, got {capacity}")
        self.capacity = capacity
        self._ready: dict[Lane, list[QueuedFrame]] = {lane: [] for lane in Lane}
        # Each ready list's sort keys beside it: bisect compares tuples in C instead of
        # calling a key function a dozen times a frame.
        self._ready_keys: dict[Lane, list[tuple[float, int]]] = {lane: [] for lane in Lane}
        self._pending: dict[Lane, list[_Entry]] = {lane: [] for lane in Lane}
        self._depth: dict[Lane, int] = dict.fromkeys(Lane, 0)
        self._items: dict[int, QueuedFrame] = {}
        self._groups: dict[Key, list[QueuedFrame]] = {}
        self._chains: dict[Key, list[QueuedFrame]] = {}
        self._repeats: dict[int, QueuedFrame] = {}
        self._deadlines: list[_Entry] = []
        #: bumped whenever a relay's frames change: a cache of relay_chains() is stale
        self.chains_version = 0

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[QueuedFrame]:
        return iter(list(self._items.values()))

    def depth(self, lane: Lane) -> int:
        return self._depth[lane]

    def depths(self) -> dict[Lane, int]:
        return dict(self._depth)

    def has_room(self, lane: Lane) -> bool:
        """Each lane has its own bound, so a flood of background frames never blocks a stop."""
        return self._depth[lane] < self.capacity

    def add(self, item: QueuedFrame) -> None:
        item.queued, item.released = True, False
        item.generation += 1
        self._items[item.seq] = item
        self._depth[item.lane] += 1
        entry: _Entry = (item.not_before, item.seq, item.generation, item)
        heapq.heappush(self._pending[item.lane], entry)
        if item.latest is not None:
            heapq.heappush(self._deadlines, (item.latest, item.seq, item.generation, item))
        if item.group is not None:
            self._groups.setdefault(item.group, []).append(item)
        if item.order is not None:
            self._chains.setdefault(item.order, []).append(item)
            self.chains_version += 1
        if item.copy > 1:
            self._repeats[item.seq] = item

    def remove(self, item: QueuedFrame) -> None:
        if not item.queued:
            return
        item.queued = False
        del self._items[item.seq]
        self._depth[item.lane] -= 1
        if item.released:
            ready, keys = self._ready[item.lane], self._ready_keys[item.lane]
            at = bisect.bisect_left(keys, (item.deadline, item.seq))
            while ready[at] is not item:
                at += 1
            del ready[at]
            del keys[at]
            item.released = False
        for index, key in ((self._groups, item.group), (self._chains, item.order)):
            if key is not None:
                members = index[key]
                members.remove(item)
                if not members:
                    del index[key]
        if item.order is not None:
            self.chains_version += 1
        self._repeats.pop(item.seq, None)

    def release(self, until: float) -> None:
        """Move every frame whose not-before is at most ``until`` to its ready list."""
        for lane, heap in self._pending.items():
            while heap and (not _live(heap[0]) or heap[0][0] <= until):
                entry = heapq.heappop(heap)
                item = entry[3]
                if _live(entry) and not item.released:
                    item.released = True
                    key = (item.deadline, item.seq)
                    keys = self._ready_keys[lane]
                    at = bisect.bisect_right(keys, key)
                    keys.insert(at, key)
                    self._ready[lane].insert(at, item)

    def ready(self, lane: Lane) -> list[QueuedFrame]:
        """The lane's released frames, most urgent first (do not modify)."""
        return self._ready[lane]

    def next_not_before(self) -> float | None:
        """The soonest not-before among frames not yet released."""
        soonest: float | None = None
        for heap in self._pending.values():
            while heap and not _live(heap[0]):
                heapq.heappop(heap)
            if heap and (soonest is None or heap[0][0] < soonest):
                soonest = heap[0][0]
        return soonest

    def next_deadline(self) -> float | None:
        """The soonest latest deadline of a queued frame."""
        heap = self._deadlines
        while heap and not _live(heap[0]):
            heapq.heappop(heap)
        return heap[0][0] if heap else None

    def past_deadline(self, now: float) -> list[QueuedFrame]:
        """Queued frames whose latest deadline is before ``now`` (still queued)."""
        heap, out = self._deadlines, []
        while heap and (not _live(heap[0]) or heap[0][0] < now):
            entry = heapq.heappop(heap)
            if _live(entry):
                out.append(entry[3])
        return out

    def relay_chains(self) -> list[list[QueuedFrame]]:
        """Frames of one relay, where more than one is queued, in the order they must go."""
        return [
            sorted(chain, key=lambda q: q.order_rank)
            for chain in self._chains.values()
            if len(chain) > 1
        ]

    def replaceable_by(self, new: QueuedFrame, now: float) -> list[QueuedFrame]:
        """Queued frames that ``new`` may replace (same group and lane, not due later)."""
        if not new.coalesce or new.group is None:
            return []
        due_new = max(new.not_before, now)
        return [
            old
            for old in self._groups.get(new.group, ())
            if old.lane == new.lane and old.coalesce and due_new <= max(old.not_before, now)
        ]

    def moot_repeats(self, sent: QueuedFrame) -> list[QueuedFrame]:
        """Queued repeats of older submissions in the family of ``sent``."""
        if sent.conflict is None:
            return []
        return [
            item
            for item in self._repeats.values()
            if item.conflict == sent.conflict and item.origin < sent.origin
        ]
