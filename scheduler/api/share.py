"""``GET /status`` answers: one build shared by every request while it is fresh."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

from scheduler.clock import Clock


class StatusShare:
    """One status build, encoded once, served to every request while it is fresh.

    A build holds the engine's lock (4.3 ms for 96 cameras); 200 clients asking back
    to back held it most of the time and left tour frames 1.5 s late at p99
    (bench/api.py). So requests arriving while a build runs wait for it and share it,
    and a snapshot serves for ``max_age`` seconds from when its build began. Any
    command through the API makes the next answer a fresh build, so a client sees
    the effect of its own command.

    :meth:`fresh` never blocks (the event loop serves a fresh snapshot itself);
    :meth:`get` may build, so it runs on a worker thread.
    """

    def __init__(
        self,
        build: Callable[[], dict[str, Any]],
        encode: Callable[[dict[str, Any]], bytes],
        clock: Clock,
        max_age: float,
    ) -> None:
        self._build, self._encode, self._clock, self._max_age = build, encode, clock, max_age
        self._lock = threading.Lock()
        # (data, when its build began, the generation it was built for), replaced whole
        # so that fresh() reads one consistent snapshot without the lock.
        self._snap: tuple[bytes | None, float, int] = (None, -math.inf, 0)
        self._generation = 0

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

    def invalidate(self) -> None:
        # Not under the lock: a command must not wait for a build. A build that began
        # before this carries the old generation and is not shared after it.
        self._generation += 1
