"""The one place that reads time.

Everything that needs "now" or has to wait takes a :class:`Clock`. Production code
gets :class:`SystemClock`; tests get :class:`scheduler.testing.FakeClock`, which never
sleeps. Monotonic seconds are for pacing and timeouts; wall time (aware UTC) is for
calendars and logs.

A thread that sleeps to a deadline and may be woken early waits on a :class:`Wakeup`
rather than a :class:`threading.Event`: same calls, one lock kept for good instead of a
condition and a fresh lock per wait. ``bench/wake.py`` measures it: on a 2-vCPU VM a
timed wait and an 8-byte write to a pty cost the thread 80-121 us of CPU on a Wakeup
against 138-155 us on an Event (``time.sleep``, which nothing can cut short: 82-116 us).
"""

from __future__ import annotations

import threading
import time
from datetime import UTC, datetime
from typing import Protocol


class Signal(Protocol):
    """What a clock waits on: a :class:`threading.Event` or a :class:`Wakeup`."""

    def is_set(self) -> bool: ...

    def wait(self, timeout: float | None = None) -> bool: ...


class Wakeup:
    """A flag one thread waits on and any thread sets (an Event for a single waiter).

    Unset, its lock is held; ``set`` releases it (any thread may release a plain lock),
    so the waiter's timed acquire returns at once. ``wait`` and ``clear`` belong to the
    one waiting thread; any thread may ``set``.
    """

    __slots__ = ("_lock",)

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._lock.acquire()

    def is_set(self) -> bool:
        return not self._lock.locked()

    def set(self) -> None:
        try:  # noqa: SIM105 - called per kick; suppress() would add a context manager
            self._lock.release()
        except RuntimeError:
            pass  # already set

    def clear(self) -> None:
        self._lock.acquire(False)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until set or ``timeout`` seconds pass; whether it is set (it stays set)."""
        if timeout is None:
            taken = self._lock.acquire()
        elif timeout <= 0:
            return self.is_set()
        else:
            taken = self._lock.acquire(True, timeout)
        if taken:
            self.set()  # leave it set, as an Event's wait does
        return taken


class Clock(Protocol):
    """What the rest of the code may ask of time."""

    def monotonic(self) -> float:
        """Seconds on a clock that never goes backwards."""
        ...

    def now(self) -> datetime:
        """The wall-clock instant, timezone-aware, in UTC."""
        ...

    def wait(self, event: Signal, timeout: float | None) -> bool:
        """Block until ``event`` is set or ``timeout`` seconds pass; True if set."""
        ...

    def sleep(self, seconds: float) -> None:
        """Block for ``seconds`` (no-op for zero or negative)."""
        ...


class SystemClock:
    """The real clock: ``time.monotonic`` and ``datetime.now(UTC)``."""

    def monotonic(self) -> float:
        return time.monotonic()

    def now(self) -> datetime:
        return datetime.now(UTC)

    def wait(self, event: Signal, timeout: float | None) -> bool:
        if timeout is not None and timeout <= 0:
            return event.is_set()
        return event.wait(timeout)

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)
