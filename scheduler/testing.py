"""Test doubles that ship with the package, so any test (ours or a user's) can use them.

:class:`FakeClock` is a clock that never sleeps: time moves only when a test calls
:meth:`FakeClock.advance` or :meth:`FakeClock.advance_to`, or, with ``autojump=True``,
whenever code waits with a timeout: the wait moves the clock forward by its whole
timeout at once, without looking at what other threads could still do first (it does
not detect idleness, as trio's autojump clock does), and then says whether the event
was set. Two threads waiting at once each add their own timeout. So autojump suits
code with one thread that waits on the clock (an arbiter's own thread, a retry loop);
tests with several threads advance the clock themselves.

:class:`NullPort` is a port (a :class:`~scheduler.bus.transport.Transport`) that takes
every frame and answers nothing: for measuring or driving an arbiter with no line.
"""

from __future__ import annotations

import threading
from datetime import UTC, datetime, timedelta

from scheduler.clock import Signal


class FakeClock:
    """A deterministic clock; refuses to go backwards."""

    def __init__(
        self,
        start: datetime | None = None,
        *,
        monotonic_start: float = 1000.0,
        autojump: bool = False,
    ) -> None:
        self._wall0 = start or datetime(2026, 1, 1, tzinfo=UTC)
        if self._wall0.tzinfo is None:
            raise ValueError("FakeClock start must be timezone-aware")
        self._mono0 = monotonic_start
        self._elapsed = 0.0
        self.autojump = autojump
        self._lock = threading.Condition()

    def monotonic(self) -> float:
        with self._lock:
            return self._mono0 + self._elapsed

    def now(self) -> datetime:
        with self._lock:
            return self._wall0 + timedelta(seconds=self._elapsed)

    def advance(self, seconds: float) -> None:
        """Move time forward by ``seconds`` and wake every waiter."""
        if seconds < 0:
            raise ValueError("FakeClock cannot go backwards")
        with self._lock:
            self._elapsed += seconds
            self._lock.notify_all()

    def advance_to(self, monotonic: float) -> None:
        """Move time forward to the monotonic instant ``monotonic`` (no-op if past)."""
        with self._lock:
            target = monotonic - self._mono0
            if target > self._elapsed:
                self._elapsed = target
                self._lock.notify_all()

    def wait(self, event: Signal, timeout: float | None) -> bool:
        """Wait for ``event`` until ``timeout`` seconds of this clock pass; whether it is set.

        Without a timeout the wait blocks on the event for real. With ``autojump`` the
        clock jumps forward by ``timeout`` at once (see the module docstring).
        """
        if event.is_set():
            return True
        if timeout is None:
            # Nothing but the event can end this wait; block on it for real.
            return event.wait()
        if self.autojump:
            self.advance(max(0.0, timeout))
            return event.is_set()
        deadline = self.monotonic() + timeout
        with self._lock:
            while not event.is_set() and self._mono0 + self._elapsed < deadline:
                self._lock.wait(0.01)
        return event.is_set()

    def sleep(self, seconds: float) -> None:
        self.wait(threading.Event(), max(0.0, seconds))


class NullPort:
    """A port that takes every frame at once and never answers."""

    is_open = True

    def __init__(self, url: str = "null://port") -> None:
        self.url = url

    def write(self, data: bytes) -> None:
        pass

    def read(self, size: int, timeout: float | None) -> bytes:
        return b""

    def close(self) -> None:
        pass
