"""Test doubles that ship with the package, so any test (ours or a user's) can use them.

:class:`FakeClock` is a clock that never sleeps: time moves only when a test calls
:meth:`FakeClock.advance`, or, with ``autojump=True``, when code waits and nothing
else can happen (the wait jumps straight to its deadline).
"""

from __future__ import annotations

import threading
from datetime import UTC, datetime, timedelta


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

    def wait(self, event: threading.Event, timeout: float | None) -> bool:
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
