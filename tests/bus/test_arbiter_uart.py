"""UART pacing on a fake serial port whose transmit buffer drains at the line's rate.

The fake UART sends what it is given back to back, a byte time a byte, and reports
``out_waiting`` from the fake clock; a test can also script what it reports (an
adapter that says nothing has gone, one that fails). The arbiter must keep at most
one frame queued behind the one on the wire, book each frame to start when the wire
frees, and still put a stop first.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import BusEvent, PortEvent, PortState, SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.pacing import LineFormat
from scheduler.bus.waker import Pacing
from scheduler.errors import PortLostError
from scheduler.protocol import FRAME_LEN, Frame, GotoPreset, Stop, ZoomLensSpeed, decode
from scheduler.testing import FakeClock

from .conftest import FakeTransport, drive

FT = 80 / 9600
BT = 10 / 9600


class FakeUart:
    """A serial port that queues bytes and sends them at ``byte_time`` each."""

    uart_paced = True

    def __init__(self, clock: FakeClock, byte_time: float = BT) -> None:
        self.clock, self.byte_time = clock, byte_time
        self.url = "fake://uart"
        self.is_open = True
        self.busy_until = 0.0
        # (handed over, started on the wire, bytes, out_waiting when handed over)
        self.writes: list[tuple[float, float, bytes, int]] = []
        self.scripted: list[int | Exception] = []  # out_waiting answers to give first
        self.asked = 0

    def out_waiting(self) -> int:
        self.asked += 1
        if self.scripted:
            answer = self.scripted.pop(0)
            if isinstance(answer, Exception):
                self.is_open = False
                raise answer
            return answer
        return self._backlog(self.clock.monotonic())

    def _backlog(self, now: float) -> int:
        return max(0, math.ceil((self.busy_until - now) / self.byte_time - 1e-6))

    def write(self, data: bytes) -> None:
        if not self.is_open:
            raise PortLostError("port fake://uart lost: closed")
        now = self.clock.monotonic()
        start = max(now, self.busy_until)
        self.writes.append((now, start, bytes(data), self._backlog(now)))
        self.busy_until = start + len(data) * self.byte_time

    def read(self, size: int, timeout: float | None) -> bytes:
        return b""

    def close(self) -> None:
        self.is_open = False

    def wire_starts(self) -> list[float]:
        return [start for _, start, _, _ in self.writes]

    def frames(self) -> list[Frame]:
        return [Frame.from_bytes(data) for _, _, data, _ in self.writes]


_names = itertools.count()


@pytest.fixture
def uart(clock: FakeClock) -> FakeUart:
    return FakeUart(clock)


@pytest.fixture
def make_uart_bus(uart: FakeUart, clock: FakeClock) -> Iterator[Callable[..., BusArbiter]]:
    made: list[BusArbiter] = []

    def make(**options: Any) -> BusArbiter:
        bus = BusArbiter(lambda: uart, clock=clock, name=f"fake://uart-{next(_names)}", **options)
        bus.open()
        made.append(bus)
        return bus

    yield make
    for bus in made:
        bus.close(drain=False)


def test_the_uart_keeps_time_and_the_arbiter_keeps_it_one_frame_ahead(
    make_uart_bus: Callable[..., BusArbiter], uart: FakeUart, clock: FakeClock
) -> None:
    bus = make_uart_bus()
    assert bus.pacing is Pacing.UART
    sent: list[float] = []
    bus.add_listener(lambda e: sent.append(e.at_monotonic) if isinstance(e, SentFrame) else None)
    for i in range(40):
        bus.submit(1 + i % 96, GotoPreset(1 + i % 32), coalesce=False)
    steps = 0
    while (step := bus.pump()) is not None:
        steps += 1
        clock.advance_to(step)
    starts = uart.wire_starts()
    assert len(starts) == 40
    # Back to back on the wire: exactly a frame time apart, no gap and no overlap.
    assert [b - a for a, b in itertools.pairwise(starts)] == pytest.approx([FT] * 39, abs=1e-9)
    # Every frame after the first was handed over while the one before still drained,
    # with never more than that one frame in the driver.
    for handed, start, _, backlog in uart.writes[1:]:
        assert start > handed
        assert 0 < backlog <= FRAME_LEN
    # The arbiter books the start the wire gives, and wakes once a frame.
    assert sent == pytest.approx(starts, abs=1e-9)
    assert steps <= 41
    assert bus.stats().pacing is Pacing.UART
    assert bus.stats().as_dict()["pacing"] == "uart"


def test_a_stop_goes_next_behind_at_most_the_frame_queued(
    make_uart_bus: Callable[..., BusArbiter], uart: FakeUart, clock: FakeClock
) -> None:
    bus = make_uart_bus()
    t0 = clock.monotonic()
    for i in range(60):
        bus.submit(1 + i % 90, ZoomLensSpeed(i % 4), coalesce=False)
    drive(bus, clock, t0 + 10.2 * FT)
    asked = clock.monotonic()
    ticket = bus.submit(95, Stop(), lane=Lane.SAFETY)
    drive(bus, clock, t0 + 40 * FT)
    stops = [
        start
        for start, frame in zip(uart.wire_starts(), uart.frames(), strict=True)
        if frame.address == 95
    ]
    assert stops, "the stop went out"
    # On the wire within two frame times: the one draining and the one queued.
    assert stops[0] - asked <= 2 * FT + 1e-9
    assert ticket.sent_at[0] == pytest.approx(stops[0])


def test_a_backlog_from_elsewhere_drains_to_one_frame_before_the_next(
    make_uart_bus: Callable[..., BusArbiter], uart: FakeUart, clock: FakeClock
) -> None:
    bus = make_uart_bus()
    t0 = clock.monotonic()
    # The driver still holds 5 frames (written before this arbiter took the line, say).
    uart.busy_until = t0 + 5 * FT
    bus.submit(3, GotoPreset(2))
    drive(bus, clock, t0 + 10 * FT)
    handed, start, _, backlog = uart.writes[0]
    assert backlog <= FRAME_LEN
    assert handed == pytest.approx(t0 + 4 * FT, abs=1e-9)
    assert start == pytest.approx(t0 + 5 * FT, abs=1e-9)


def test_an_adapter_that_reports_its_buffer_empty_still_gets_a_frame_time_a_frame(
    make_uart_bus: Callable[..., BusArbiter], uart: FakeUart, clock: FakeClock
) -> None:
    # Some USB adapters pass bytes on to their own FIFO at once: out_waiting says 0.
    # The wire is still busy until the last frame's computed end.
    bus = make_uart_bus()
    uart.scripted = [0] * 100
    sent: list[float] = []
    bus.add_listener(lambda e: sent.append(e.at_monotonic) if isinstance(e, SentFrame) else None)
    for i in range(10):
        bus.submit(1 + i, GotoPreset(1), coalesce=False)
    drive(bus, clock, clock.monotonic() + 1.0)
    handed = [at for at, _, _, _ in uart.writes]
    assert len(handed) == 10
    assert [b - a for a, b in itertools.pairwise(sent)] == pytest.approx([FT] * 9, abs=1e-9)
    # Never more than one frame ahead of the wire.
    assert all(0 <= start - at <= FT for at, start in zip(handed, sent, strict=True))


def test_a_failing_out_waiting_is_a_lost_port_and_the_queue_survives(
    make_uart_bus: Callable[..., BusArbiter], uart: FakeUart, clock: FakeClock
) -> None:
    events: list[BusEvent] = []
    bus = make_uart_bus(retry_initial=0.5)
    bus.add_listener(events.append)
    uart.scripted = [PortLostError("port fake://uart lost: input/output error")]
    ticket = bus.submit(4, GotoPreset(7))
    bus.pump()
    assert bus.state is PortState.LOST
    uart.is_open = True  # the factory hands the same (now working) port back
    drive(bus, clock, clock.monotonic() + 1.0)
    assert bus.state is PortState.OPEN
    assert ticket.sent_at
    assert [decode(f) for f in uart.frames()] == [GotoPreset(7)]
    states = [e.state for e in events if isinstance(e, PortEvent)]
    assert states == [PortState.OPEN, PortState.LOST, PortState.OPEN]


def test_extra_gap_is_timed_by_the_arbiter_on_top_of_the_uart(
    make_uart_bus: Callable[..., BusArbiter], uart: FakeUart, clock: FakeClock
) -> None:
    bus = make_uart_bus(extra_gap=0.002)
    for i in range(10):
        bus.submit(1 + i, GotoPreset(1), coalesce=False)
    drive(bus, clock, clock.monotonic() + 1.0)
    starts = uart.wire_starts()
    assert [b - a for a, b in itertools.pairwise(starts)] == pytest.approx(
        [FT + 0.002] * 9, abs=1e-9
    )


@pytest.mark.parametrize(
    ("mode", "expected", "why"),
    [
        (None, Pacing.UART, "a serial port whose driver reports its buffer"),
        ("software", Pacing.SOFTWARE, "forced: an adapter whose out_waiting lies"),
        (Pacing.UART, Pacing.UART, "forced UART on a port that has out_waiting"),
    ],
)
def test_pacing_mode_is_chosen_per_port(
    make_uart_bus: Callable[..., BusArbiter],
    mode: str | Pacing | None,
    expected: Pacing,
    why: str,
) -> None:
    bus = make_uart_bus(pacing_mode=mode)
    assert bus.pacing is expected, why
    assert bus.stats().pacing is expected, why


def test_a_port_without_a_buffer_count_is_software_paced_even_when_uart_is_asked(
    clock: FakeClock,
) -> None:
    class Line:
        def __call__(self) -> FakeTransport:
            return FakeTransport(clock, self)  # type: ignore[arg-type]

    bus = BusArbiter(Line(), clock=clock, name="fake://plain", pacing_mode="uart")
    bus.open()
    try:
        assert bus.pacing is Pacing.SOFTWARE
        assert bus.stats().as_dict()["pacing"] == "software"
    finally:
        bus.close(drain=False)


def test_software_pacing_at_another_baud_uses_that_byte_time(clock: FakeClock) -> None:
    fmt = LineFormat(baud=19200)
    port = FakeUart(clock, byte_time=fmt.byte_time)
    bus = BusArbiter(lambda: port, fmt, clock=clock, name="fake://uart-19200")
    bus.open()
    try:
        for i in range(10):
            bus.submit(1 + i, GotoPreset(1), coalesce=False)
        drive(bus, clock, clock.monotonic() + 1.0)
    finally:
        bus.close(drain=False)
    starts = port.wire_starts()
    assert [b - a for a, b in itertools.pairwise(starts)] == pytest.approx(
        [fmt.frame_time()] * 9, abs=1e-9
    )
