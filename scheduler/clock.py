"""The one place that reads time.

Everything that needs "now" or has to wait takes a :class:`Clock`. Production code
gets :class:`SystemClock`; tests get :class:`scheduler.testing.FakeClock`, which never
sleeps. Monotonic seconds are for pacing and timeouts; wall time (aware UTC) is for
calendars and logs.
"""

from __future__ import annotations

import threading
import time
from datetime import UTC, datetime
from typing import Protocol


class Clock(Protocol):
    """What the rest of the code may ask of time."""

    def monotonic(self) -> float:
        """Seconds on a clock that never goes backwards."""
        ...

    def now(self) -> datetime:
        """The wall-clock instant, timezone-aware, in UTC."""
        ...

    def wait(self, event: threading.Event, timeout: float | None) -> bool:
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

    def wait(self, event: threading.Event, timeout: float | None) -> bool:
        if timeout is not None and timeout <= 0:
            return event.is_set()
        return event.wait(timeout)

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)
