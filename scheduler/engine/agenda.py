"""When the engine must next look at each runner: a heap with one live entry a runner.

A runner is put on the agenda at its next action (a feed, a claim, the end of a pause);
putting it on again supersedes its earlier entry, which is skipped when it comes up
rather than searched for and removed (a heap has no cheap removal). A tick takes the
entries due and looks at no other runner, so the engine's cost per tick does not grow
with the number of runners that have nothing to do.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator
from typing import Generic, Protocol, TypeVar


class Scheduled(Protocol):
    """What the agenda needs of an entry: the sequence number of its live entry."""

    agenda_seq: int


T = TypeVar("T", bound=Scheduled)


class Agenda(Generic[T]):
    """Entries ``(at, seq, item)``; only the one whose ``seq`` is the item's counts."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, T]] = []
        self._seq = 0

    def put(self, item: T, at: float | None) -> None:
        """``item`` is next due at ``at`` (None: never); supersedes its earlier entry."""
        self._seq += 1
        item.agenda_seq = self._seq
        if at is not None:
            heapq.heappush(self._heap, (at, self._seq, item))

    def due(self, until: float) -> Iterator[tuple[float, T]]:
        """Take the live entries due by ``until``, soonest first (each taken off)."""
        heap = self._heap
        while heap and heap[0][0] <= until:
            at, seq, item = heapq.heappop(heap)
            if seq == item.agenda_seq:
                yield at, item

    def put_back(self, item: T, at: float) -> None:
        """Return an entry taken by :meth:`due` but not acted on, unchanged."""
        heapq.heappush(self._heap, (at, item.agenda_seq, item))

    def next_at(self) -> float | None:
        """When the soonest live entry is due (None: nothing on the agenda)."""
        heap = self._heap
        while heap and heap[0][2].agenda_seq != heap[0][1]:
            heapq.heappop(heap)  # superseded by a later entry of the same item
        return heap[0][0] if heap else None

    def __len__(self) -> int:
        return len(self._heap)
