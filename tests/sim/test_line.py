"""Many receivers on one simulated line: dispatch, records, garbage, answers, registry."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scheduler.errors import TransportError
from scheduler.protocol import (
    AuxOn,
    Command,
    GotoPreset,
    Move,
    Pan,
    PositionReader,
    PositionReport,
    ReportPosition,
    SavePreset,
    Stop,
    encode,
)
from scheduler.sim.line import SimLine, TraceEvent, get_line, reset_lines
from scheduler.testing import FakeClock

RIGHT_FAST = Move(pan=Pan.RIGHT, pan_speed=0x40)


@pytest.fixture(autouse=True)
def _fresh_registry() -> Iterator[None]:
    reset_lines()
    yield
    reset_lines()


def frame_bytes(address: int, command: Command) -> bytes:
    return encode(address, command).to_bytes()


def test_frames_reach_their_receiver_with_the_line_time(clock: FakeClock) -> None:
    line = SimLine(range(1, 9), clock=clock)
    t0 = clock.monotonic()
    line.write(frame_bytes(3, RIGHT_FAST))
    clock.advance(1.0)
    line.write(frame_bytes(3, Stop()))
    assert [(r.at, r.address, r.command) for r in line.received] == [
        (t0, 3, RIGHT_FAST),
        (t0 + 1.0, 3, Stop()),
    ]
    assert line.state(3).pan == pytest.approx(100.0)
    assert line.state(4).pan == 0.0, "other receivers ignore frames not for them"


def test_bytes_in_any_chunks_make_the_same_frames(clock: FakeClock) -> None:
    line = SimLine(range(1, 9), clock=clock)
    data = frame_bytes(2, AuxOn(1)) + frame_bytes(5, AuxOn(3))
    t0 = clock.monotonic()
    for i, byte in enumerate(data):
        line.write(bytes([byte]))
        if i == 10:
            clock.advance(0.5)
    assert [(r.address, r.at) for r in line.received] == [(2, t0), (5, t0 + 0.5)]
    assert line.state(5).relays_on == {3: t0 + 0.5}, "a frame's time is when it completed"


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(1, 7), max_size=20))
def test_chunking_never_changes_what_receivers_get(cuts: list[int]) -> None:
    line = SimLine(range(1, 9), clock=FakeClock())
    data = b"".join(frame_bytes(a, GotoPreset(a)) for a in range(1, 9))
    position = 0
    for cut in cuts:
        line.write(data[position : position + cut])
        position += cut
    line.write(data[position:])
    assert [r.command for r in line.received] == [GotoPreset(a) for a in range(1, 9)]


def test_frame_to_an_address_with_no_receiver_is_recorded_and_ignored(clock: FakeClock) -> None:
    line = SimLine([1, 2], clock=clock)
    line.write(frame_bytes(50, ReportPosition()))
    (reception,) = line.received
    assert (reception.address, reception.delivered) == (50, False)
    assert line.read() == b"", "nobody answers for an absent receiver"
    assert line.stats().unaddressed == 1


def test_bad_checksum_is_dropped_silently_but_counted(clock: FakeClock) -> None:
    line = SimLine(clock=clock)
    good = frame_bytes(1, GotoPreset(3))
    bad = good[:7] + bytes([good[7] ^ 0x01])
    line.write(bad + good)
    assert [r.command for r in line.received] == [GotoPreset(3)]
    stats = line.stats()
    assert (stats.bad_checksums, stats.garbage_bytes, stats.delivered) == (1, 8, 1)


def test_bad_frame_split_over_two_garbage_runs_is_counted_once(clock: FakeClock) -> None:
    line = SimLine(clock=clock)
    # An inner 0xB0 makes the reader wait for more input half-way through the bad frame.
    bad = bytes([0xB0, 0x00, 0xB0, 0x00, 0x00, 0x00, 0xBF, 0x00])
    line.write(bad)
    line.write(frame_bytes(1, Stop()))
    stats = line.stats()
    assert (stats.bad_checksums, stats.garbage_bytes, stats.delivered) == (1, 8, 1)


def test_noise_is_counted_as_garbage(clock: FakeClock) -> None:
    line = SimLine(clock=clock)
    line.write(b"\x00\xff\x12" + frame_bytes(9, Stop()) + b"\xbf")
    stats = line.stats()
    assert (stats.garbage_bytes, stats.bad_checksums, stats.delivered) == (4, 0, 1)


def test_unlawful_frame_is_recorded_with_its_error_not_acted_on(clock: FakeClock) -> None:
    line = SimLine(clock=clock)
    # Pan left and pan right together (byte 4 = 0x06): checksum 0x0F ^ 0x06 ^ 0x20.
    line.write(bytes([0xB0, 0x00, 0x00, 0x06, 0x20, 0x00, 0xBF, 0x29]))
    (reception,) = line.received
    assert reception.command is None and not reception.delivered
    assert reception.error is not None and "both set" in reception.error
    clock.advance(5.0)
    assert line.state(1).pan == 0.0
    assert line.stats().unlawful == 1


def test_wrong_line_settings_reach_receivers_as_garbage(clock: FakeClock) -> None:
    line = SimLine(clock=clock)
    line.write(frame_bytes(1, RIGHT_FAST), framing_ok=False)
    assert line.received == []
    assert line.stats().garbage_bytes == 8


def test_report_position_answers_queue_for_read(clock: FakeClock) -> None:
    line = SimLine(clock=clock)
    line.write(frame_bytes(4, RIGHT_FAST))
    clock.advance(0.9)
    line.write(frame_bytes(4, ReportPosition()) + frame_bytes(5, ReportPosition()))
    assert line.in_waiting == 24
    first = line.read(5)
    rest = line.read()
    reader = PositionReader()
    assert reader.feed(first + rest) == [
        PositionReport(4, pan=256, tilt=767, zoom=0, focus=512),  # 90 deg
        PositionReport(5, pan=0, tilt=767, zoom=0, focus=512),
    ]
    assert line.read() == b""


def test_reset_input_buffer_drops_unread_answers(clock: FakeClock) -> None:
    line = SimLine(clock=clock)
    line.write(frame_bytes(1, ReportPosition()))
    line.reset_input_buffer()
    assert line.in_waiting == 0


def test_trace_says_what_each_receiver_does(clock: FakeClock) -> None:
    events: list[TraceEvent] = []
    line = SimLine([1, 2], clock=clock, trace=events.append)
    line.write(
        frame_bytes(1, SavePreset(2))
        + frame_bytes(1, GotoPreset(9))
        + frame_bytes(2, ReportPosition())
        + frame_bytes(3, Stop())
        + b"\x01"
    )
    assert [(e.kind, e.address) for e in events] == [
        ("command", 1),
        ("ignored", 1),
        ("report", 2),
        ("unaddressed", 3),
        ("garbage", None),
    ]
    assert "saved preset 2" in events[0].text
    assert "never saved" in events[1].text
    assert len(events[2].data) == 12


def test_history_keeps_only_the_latest(clock: FakeClock) -> None:
    line = SimLine(clock=clock, history=2)
    for preset in (1, 2, 3):
        line.write(frame_bytes(1, SavePreset(preset)))
    assert [r.command for r in line.received] == [SavePreset(2), SavePreset(3)]
    assert line.stats().delivered == 3


def test_commands_lists_what_one_address_got(clock: FakeClock) -> None:
    line = SimLine([1, 2], clock=clock)
    line.write(frame_bytes(1, Stop()) + frame_bytes(2, AuxOn(2)) + frame_bytes(1, AuxOn(1)))
    assert line.commands(1) == [Stop(), AuxOn(1)]


def test_state_of_an_absent_receiver_is_a_key_error(clock: FakeClock) -> None:
    with pytest.raises(KeyError, match="no receiver at address 9"):
        SimLine([1], clock=clock).state(9)


def test_named_lines_are_shared_in_a_process(clock: FakeClock) -> None:
    line = SimLine.named("yard", range(1, 5), clock=clock)
    assert SimLine.named("yard") is line
    assert SimLine.named("yard", [4, 3, 2, 1]) is line, "same set in another order"
    assert get_line("yard") is line
    assert line.clock is clock


def test_a_later_clock_is_attached_to_an_existing_line() -> None:
    line = SimLine.named("yard")
    fake = FakeClock()
    assert SimLine.named("yard", clock=fake) is line
    assert line.clock is fake


@pytest.mark.parametrize(
    ("name", "addresses", "fragment", "why"),
    [
        ("yard", [1, 2], "already has receivers 1-4, not 1,2", "addresses must match"),
        ("bad name", None, "must be letters", "names go into URLs"),
        ("", None, "must be letters", "empty name"),
    ],
)
def test_named_refuses(name: str, addresses: list[int] | None, fragment: str, why: str) -> None:
    SimLine.named("yard", range(1, 5))
    with pytest.raises(TransportError, match=fragment):
        SimLine.named(name, addresses)


def test_unknown_line_and_reset() -> None:
    SimLine.named("gate")
    reset_lines()
    with pytest.raises(TransportError, match="no simulated line named 'gate'"):
        get_line("gate")
