"""How fast the API answers ``GET /status``: a steady pace, not as fast as asked.

Two hundred clients asking back to back get some 2,500 answers a second out of the
API's process, and on a host of two cores that work takes the CPU the engine's bus
thread needs the moment a frame is due (bench/api.py: tour lateness p99 from 0.4 ms to
4 ms, exactly as much as the same load on an unrelated process costs). A status
changes at most every ``STATUS_MAX_AGE_S``, so answering faster than a few hundred a
second tells nobody anything new: each request waits for its turn, the turns a fixed
interval apart, and a request whose turn is further off than ``max_wait`` is answered
``503`` with ``Retry-After`` at once instead of queueing without end.

Pure: the caller passes the time in (the event loop's clock) and sleeps itself.
"""

from __future__ import annotations

__all__ = ["STATUS_ANSWERS_PER_S", "STATUS_MAX_WAIT_S", "Pace"]

#: answers a second; 200 clients in flight each wait about 200 / this for an answer
STATUS_ANSWERS_PER_S = 400.0
#: a turn further off than this is refused (503), so every answer comes within a second
STATUS_MAX_WAIT_S = 0.8


class Pace:
    """Turns ``1 / per_s`` apart; :meth:`turn` says how long a request waits for its own."""

    def __init__(self, per_s: float = STATUS_ANSWERS_PER_S, max_wait: float = STATUS_MAX_WAIT_S):
        if not per_s > 0 or max_wait < 0:
            raise ValueError("a pace needs per_s > 0 and max_wait >= 0")
        self._gap, self._max_wait = 1.0 / per_s, max_wait
        self._next = float("-inf")

    def turn(self, now: float) -> float | None:
        """Seconds to wait before answering, from ``now``; None: refuse (too far off).

        A refused request takes no turn, so refusals do not push the others back."""
        at = max(now, self._next)
        wait = at - now
        if wait > self._max_wait:
            return None
        self._next = at + self._gap
        return wait
