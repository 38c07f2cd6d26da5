"""The arbiter on real ports (a pty pair through pyserial, and loop://), in real time.

Bounded to a few seconds. These check that bytes arrive whole and in order and that the
line is never driven faster than its rate (a bound that cannot fail by the machine being
slow); timing figures belong to bench/bus.py.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Iterator

import pytest

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import BusEvent, PortEvent, PortState, SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.ticket import TicketState
from scheduler.bus.transport import open_transport
from scheduler.errors import QueueFullError
from scheduler.protocol import Frame, FrameReader, GotoPreset, Stop, ZoomLensSpeed

pytestmark = pytest.mark.slow

FT = 80 / 9600


class PtyReader:
    """Reads the far side of a pty in a thread, keeping every byte."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.data = bytearray()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            try:
                chunk = os.read(self.fd, 4096)
            except OSError:
                return
            if not chunk:
                return
            self.data.extend(chunk)

    def frames(self) -> list[Frame]:
        reader = FrameReader()
        items = reader.feed(bytes(self.data))
        assert reader.skipped == 0, "garbage on the line"
        return [item for item in items if isinstance(item, Frame)]


@pytest.fixture
def pty() -> Iterator[tuple[int, str]]:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    yield master, path
    for fd in (slave, master):
        with contextlib.suppress(OSError):  # a test may have closed it already
            os.close(fd)


def test_frames_cross_a_real_pty_whole_in_order_and_paced(pty: tuple[int, str]) -> None:
    master, path = pty
    reader = PtyReader(master)
    sent: list[SentFrame] = []
    commands = [(1 + i % 96, ZoomLensSpeed(i % 4)) for i in range(60)]
    with BusArbiter(path) as bus:
        bus.add_listener(lambda e: sent.append(e) if isinstance(e, SentFrame) else None)
        tickets = [bus.submit(a, c, coalesce=False) for a, c in commands]
        stop = bus.submit(50, Stop(), lane=Lane.SAFETY)
        deadline = time.monotonic() + 10
        for ticket in [*tickets, stop]:
            assert ticket.wait(max(0.0, deadline - time.monotonic())) is TicketState.SENT
    wait_until = time.monotonic() + 2
    while len(reader.data) < 62 * 8 and time.monotonic() < wait_until:
        time.sleep(0.01)
    frames = reader.frames()
    assert frames == [e.frame for e in sent]
    assert len(frames) == 62
    starts = [e.at_monotonic for e in sent]
    # Never faster than the line: 62 frames need at least 61 slots (less the slack).
    assert starts[-1] - starts[0] >= 61 * FT * 0.99


def test_pty_closed_under_the_arbiter_is_reported(pty: tuple[int, str]) -> None:
    master, path = pty
    events: list[BusEvent] = []
    lost = threading.Event()

    def listen(event: BusEvent) -> None:
        events.append(event)
        if isinstance(event, PortEvent) and event.state is PortState.LOST:
            lost.set()

    with BusArbiter(path, retry_initial=0.05, retry_max=0.1) as bus:
        bus.add_listener(listen)
        os.close(master)
        # Keep frames coming until a write fails (at once, or once the pty's buffer is full).
        for i in range(2000):
            if lost.is_set():
                break
            try:
                bus.submit(1 + i % 96, GotoPreset(1 + i % 32), coalesce=False, timeout=0.2)
            except QueueFullError:
                break  # a lost port does not drain: the queue fills, which is right
        assert lost.wait(10)
        assert bus.state is PortState.LOST
        bus.close(drain=False)
    reasons = [e.error for e in events if isinstance(e, PortEvent) and e.state is PortState.LOST]
    assert reasons and path in (reasons[0] or "")


def test_loop_url_carries_frames() -> None:
    port = open_transport("loop://")
    with BusArbiter(lambda: port, name="loop://integration") as bus:
        ticket = bus.submit(1, GotoPreset(3))
        assert ticket.wait(5) is TicketState.SENT
        assert port.read(8, timeout=1.0) == bytes.fromhex("B0 00 00 07 00 03 BF 0B")
