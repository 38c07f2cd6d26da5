"""``GET /status`` answers: one build shared by every request while it is fresh."""

from __future__ import annotations

import asyncio
import math
import threading
from collections.abc import Awaitable, Callable
from typing import Generic, TypeVar

from scheduler.clock import Clock

T = TypeVar("T")


class StatusShare(Generic[T]):
    """One status build, encoded once, served to every request while it is fresh.

    A build holds the engine's lock (4.3 ms for 96 cameras); 200 clients asking back
    to back held it most of the time and left tour frames 1.5 s late at p99
    (bench/api.py). So requests arriving while a build runs wait for it and share it,
    and a snapshot serves for ``max_age`` seconds from when its build began. Any
    command through the API makes the next answer a fresh build, so a client sees
    the effect of its own command.

    :meth:`fresh` never blocks (the event loop serves a fresh snapshot itself);
    :meth:`get` may build, so it runs on a worker thread; :meth:`snapshot` is what the
    event loop awaits: at most one build in flight, every request that arrives during
    it awaits the same one (no pile of worker threads queueing on the lock, each of
    which would compete with the bus's threads for the interpreter lock).
    """

    def __init__(
        self,
        build: Callable[[], T],
        encode: Callable[[T], bytes],
        clock: Clock,
        max_age: float,
    ) -> None:
        self._build, self._encode, self._clock, self._max_age = build, encode, clock, max_age
        self._lock = threading.Lock()
        # (data, when its build began, the generation it was built for), replaced whole
        # so that fresh() reads one consistent snapshot without the lock.
        self._snap: tuple[bytes | None, float, int] = (None, -math.inf, 0)
        self._generation = 0
        self._building: tuple[asyncio.Future[bytes], int] | None = None

    def fresh(self) -> bytes | None:
        data, began, built_for = self._snap
        if data is None or built_for != self._generation:
            return None
        return data if self._clock.monotonic() - began <= self._max_age else None

    def get(self) -> bytes:
        with self._lock:
            data = self.fresh()
            if data is None:
                generation, began = self._generation, self._clock.monotonic()
                data = self._encode(self._build())
                self._snap = (data, began, generation)
            return data

    async def snapshot(self, offload: Callable[[Callable[[], bytes]], Awaitable[bytes]]) -> bytes:
        """A fresh snapshot: the one at hand, the build in flight, or a new build (run
        by ``offload`` on a worker thread)."""
        data = self.fresh()
        if data is not None:
            return data
        building = self._building
        if building is None or building[0].done() or building[1] != self._generation:
            # A build begun before a command does not answer a request after it.
            future = asyncio.ensure_future(offload(self.get))
            building = self._building = (future, self._generation)
        return await asyncio.shield(building[0])

    def invalidate(self) -> None:
        # Not under the lock: a command must not wait for a build. A build that began
        # before this carries the old generation and is not shared after it.
        self._generation += 1
