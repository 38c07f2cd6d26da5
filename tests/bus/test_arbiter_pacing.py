"""Pacing on a fake clock: absolute slots, extra gap, per-address gap.

The fake transport accepts bytes at once, like a pty or a USB adapter: only the
arbiter's wire-time arithmetic can keep frames apart.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import pytest

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.pacing import LineFormat
from scheduler.protocol import GotoPreset, ZoomLensSpeed
from scheduler.testing import FakeClock

from .conftest import FakeLine, drive

FT = 80 / 9600  # 8 bytes x 10 bits at 9600 baud


def gaps(starts: list[float]) -> list[float]:
    return [b - a for a, b in itertools.pairwise(starts)]


def test_saturated_line_spaces_frames_exactly_one_frame_time(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    for i in range(50):
        bus.submit(1 + i % 96, GotoPreset(1 + i % 32), coalesce=False)
    drive(bus, clock, clock.monotonic() + 1.0)
    assert len(line.writes) == 50
    assert gaps(line.starts()) == pytest.approx([FT] * 49, abs=1e-9)


def test_no_faster_than_the_line_however_fast_the_port_takes_bytes(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    # 200 frames queued at once on a port that never blocks: the last leaves 199
    # frame times after the first, not a moment sooner.
    bus = make_bus(capacity=256)
    for i in range(200):
        bus.submit(1 + i % 96, ZoomLensSpeed(i % 4), coalesce=False)
    drive(bus, clock, clock.monotonic() + 5.0)
    starts = line.starts()
    assert len(starts) == 200
    assert starts[-1] - starts[0] == pytest.approx(199 * FT, abs=1e-9)
    assert min(gaps(starts)) == pytest.approx(FT, abs=1e-9)


@pytest.mark.parametrize(
    ("fmt", "frame_time", "why"),
    [
        (LineFormat(baud=4800), 80 / 4800, "4800 8N1: 16.667 ms"),
        (LineFormat(baud=19200), 80 / 19200, "19200 8N1: 4.167 ms"),
        (LineFormat(stop_bits=2), 88 / 9600, "8N2: 11 bits a byte"),
    ],
)
def test_pacing_follows_the_line_format(
    *,
    make_bus: Callable[..., BusArbiter],
    line: FakeLine,
    clock: FakeClock,
    fmt: LineFormat,
    frame_time: float,
    why: str,
) -> None:
    bus = make_bus(fmt=fmt)
    for i in range(10):
        bus.submit(1 + i, GotoPreset(1))
    drive(bus, clock, clock.monotonic() + 1.0)
    assert gaps(line.starts()) == pytest.approx([frame_time] * 9, abs=1e-9), why


def test_extra_inter_frame_gap_is_added_to_every_slot(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus(extra_gap=0.002)
    for i in range(10):
        bus.submit(1 + i, GotoPreset(1))
    drive(bus, clock, clock.monotonic() + 1.0)
    assert gaps(line.starts()) == pytest.approx([FT + 0.002] * 9, abs=1e-9)
    assert bus.stats().line_limit == pytest.approx(1 / (FT + 0.002))


def test_address_gap_holds_back_only_that_address(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus(address_gap=0.080)
    t0 = clock.monotonic()
    # Three frames for address 1 and a stream for others, all due now.
    for preset in (1, 2, 3):
        bus.submit(1, GotoPreset(preset), coalesce=False)
    for i in range(30):
        bus.submit(2 + i % 10, ZoomLensSpeed(i % 4), coalesce=False)
    drive(bus, clock, t0 + 1.0)
    to_one = [at for at, frame in line.frames() if frame.address == 1]
    # The line is busy, so each waits for the first slot after its 80 ms: the tenth.
    assert [t - to_one[0] for t in to_one] == pytest.approx([0.0, 10 * FT, 20 * FT], abs=1e-9)
    # The others kept the line busy meanwhile: every slot was used.
    starts = line.starts()
    assert len(starts) == 33
    assert gaps(starts) == pytest.approx([FT] * 32, abs=1e-9)


def test_address_gap_with_only_one_address_waits_the_gap(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus(address_gap=0.080)
    for preset in (1, 2, 3):
        bus.submit(7, GotoPreset(preset), coalesce=False)
    drive(bus, clock, clock.monotonic() + 1.0)
    assert gaps(line.starts()) == pytest.approx([0.080, 0.080], abs=1e-9)


def test_idle_line_sends_at_once_and_books_no_debt(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    bus.submit(1, GotoPreset(1))
    drive(bus, clock, clock.monotonic() + 0.5)
    # Half a second of idle line is no credit: the next two frames are a slot apart.
    t1 = clock.monotonic()
    bus.submit(2, GotoPreset(1))
    bus.submit(3, GotoPreset(1))
    drive(bus, clock, t1 + 0.5)
    starts = line.starts()
    assert starts[1] == pytest.approx(t1)
    assert starts[2] - starts[1] == pytest.approx(FT)


def test_not_before_is_honoured(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    t0 = clock.monotonic()
    bus.submit(1, GotoPreset(1), not_before=t0 + 2.5)
    assert bus.pump() == pytest.approx(t0 + 2.5)  # one wait, straight to it
    drive(bus, clock, t0 + 3.0)
    assert line.starts() == pytest.approx([t0 + 2.5])


def test_idle_arbiter_asks_to_sleep_until_a_submission(make_bus: Callable[..., BusArbiter]) -> None:
    bus = make_bus()
    assert bus.pump() is None


def test_lane_does_not_change_pacing(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    bus = make_bus()
    for i, lane in enumerate(Lane):
        bus.submit(1 + i, GotoPreset(1), lane=lane)
    drive(bus, clock, clock.monotonic() + 1.0)
    assert gaps(line.starts()) == pytest.approx([FT] * 3, abs=1e-9)


def test_a_late_frame_is_made_up_at_the_spacing_floor(
    make_bus: Callable[..., BusArbiter], line: FakeLine, clock: FakeClock
) -> None:
    # The second write blocks 0.5 ms (six tolerances): the frames after it start 0.99
    # frame times apart until the schedule is caught up, so the line loses nothing.
    sent: list[float] = []
    bus = make_bus()
    bus.add_listener(lambda e: sent.append(e.at_monotonic) if isinstance(e, SentFrame) else None)
    t0 = clock.monotonic()
    for i in range(20):
        bus.submit(1 + i, GotoPreset(1), coalesce=False)
    bus.pump()
    clock.advance_to(t0 + FT)
    line.stall = 0.0005
    drive(bus, clock, t0 + 1.0)
    assert len(sent) == 20
    assert sent[1] == pytest.approx(t0 + FT + 0.0005)
    assert min(gaps(sent)) >= 0.99 * FT - 1e-9
    assert sent[-1] == pytest.approx(t0 + 19 * FT, abs=1e-9)
