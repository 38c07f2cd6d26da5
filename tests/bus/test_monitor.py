"""Watching a line on a fake clock: frames, garbage, --count and --duration."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest

from scheduler.bus.monitor import Seen, watch
from scheduler.protocol import Frame
from scheduler.testing import FakeClock

GOTO_3 = bytes.fromhex("B0 00 00 07 00 03 BF 0B")
STOP_12 = bytes.fromhex("B0 0B 00 00 00 00 BF 04")


class ScriptedPort:
    """Returns the scripted chunks one read at a time; each read takes its timeout."""

    def __init__(self, clock: FakeClock, chunks: list[bytes]) -> None:
        self.clock, self.chunks = clock, list(chunks)
        self.url, self.is_open = "scripted://", True

    def read(self, size: int, timeout: float | None) -> bytes:
        if self.chunks:
            self.clock.advance(0.01)
            return self.chunks.pop(0)
        self.clock.advance(timeout or 0.0)
        return b""

    def write(self, data: bytes) -> None:
        raise AssertionError("a monitor never writes")

    def close(self) -> None:
        self.is_open = False


def test_frames_split_across_reads_and_garbage_are_reported(clock: FakeClock) -> None:
    port = ScriptedPort(clock, [b"\x55" + GOTO_3[:3], GOTO_3[3:] + STOP_12])
    seen: list[Seen] = []
    result = watch(port, clock, seen.append, count=2)
    assert [(s.frame, s.garbage) for s in seen] == [
        (None, b"\x55"),
        (Frame.from_bytes(GOTO_3), None),
        (Frame.from_bytes(STOP_12), None),
    ]
    # A frame is stamped when its last byte arrived: the second read, at +0.02 s.
    assert seen[1].at == datetime(2026, 1, 1, tzinfo=UTC) + timedelta(seconds=0.02)
    assert (result.frames, result.skipped_bytes) == (2, 1)


def test_duration_ends_a_quiet_watch_and_flushes_a_partial_frame(clock: FakeClock) -> None:
    port = ScriptedPort(clock, [GOTO_3, STOP_12[:5]])
    seen: list[Seen] = []
    t0 = clock.monotonic()
    result = watch(port, clock, seen.append, duration=1.0)
    assert clock.monotonic() - t0 == pytest.approx(1.0)
    assert [s.garbage for s in seen if s.garbage] == [STOP_12[:5]]
    assert (result.frames, result.skipped_bytes) == (1, 5)
