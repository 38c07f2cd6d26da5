"""Watching a line: every frame and every run of garbage seen on a port, time-stamped.

Reads only; it never writes to the line, so it needs no arbiter. Stamps are the wall
time at which the bytes were read (a frame is stamped when its last byte arrived).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime

from scheduler.bus.transport import Transport
from scheduler.clock import Clock
from scheduler.protocol import Frame, FrameReader, Garbage

READ_SIZE = 256
READ_TIMEOUT = 0.1  # how often a quiet line is checked for the end of a --duration


@dataclass(frozen=True, slots=True)
class Seen:
    """A frame (``frame``) or skipped bytes (``garbage``) read at ``at``."""

    at: datetime
    frame: Frame | None = None
    garbage: bytes | None = None


@dataclass(frozen=True, slots=True)
class WatchResult:
    frames: int
    skipped_bytes: int


def watch(
    transport: Transport,
    clock: Clock,
    report: Callable[[Seen], None],
    *,
    count: int | None = None,
    duration: float | None = None,
) -> WatchResult:
    """Report what the line carries until ``count`` frames were seen or ``duration``
    seconds passed (forever when both are None; KeyboardInterrupt ends it too)."""
    reader = FrameReader()
    end = None if duration is None else clock.monotonic() + duration
    frames = skipped = 0
    try:
        while count is None or frames < count:
            timeout = READ_TIMEOUT
            if end is not None:
                left = end - clock.monotonic()
                if left <= 0:
                    break
                timeout = min(timeout, left)
            data = transport.read(READ_SIZE, timeout)
            if not data:
                continue
            at = clock.now()
            for item in reader.feed(data):
                if isinstance(item, Garbage):
                    skipped += len(item.data)
                    report(Seen(at, garbage=item.data))
                    continue
                frames += 1
                report(Seen(at, frame=item))
                if count is not None and frames >= count:
                    break
    finally:
        if count is None or frames < count:
            # The line went quiet or the watch was ended: a partial frame is garbage now.
            at = clock.now()
            for item in reader.flush():
                if isinstance(item, Garbage):
                    skipped += len(item.data)
                    report(Seen(at, garbage=item.data))
    return WatchResult(frames, skipped)
