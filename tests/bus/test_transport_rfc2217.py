"""``rfc2217://`` ports against a real RFC 2217 server: pyserial's PortManager serving
a simulated line (:class:`scheduler.sim.rfc2217.Rfc2217Server`)."""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Iterator

import pytest

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.pacing import LineFormat
from scheduler.bus.ticket import TicketState
from scheduler.bus.transport import open_transport
from scheduler.errors import PortLostError
from scheduler.protocol import GotoPreset, PositionReport, ReportPosition, encode
from scheduler.sim.line import SimLine, reset_lines
from scheduler.sim.protocol_sim import Serial as SimSerial
from scheduler.sim.protocol_sim import install
from scheduler.sim.rfc2217 import Rfc2217Server

GOTO_3 = encode(1, GotoPreset(3)).to_bytes()
_names = itertools.count()

pytestmark = [
    # pyserial's client negotiates on real time (its open polls every 50 ms).
    pytest.mark.slow,
    pytest.mark.filterwarnings("ignore:set(Daemon|Name).. is deprecated:DeprecationWarning"),
]


@pytest.fixture(autouse=True)
def _sim() -> Iterator[None]:
    install()
    reset_lines()
    yield
    reset_lines()


class CountingPort(SimSerial):
    """A sim:// port that counts how often its line settings are applied."""

    def __init__(self, url: str) -> None:
        self.reconfigured = 0
        super().__init__(url)

    def _reconfigure_port(self) -> None:
        self.reconfigured += 1
        super()._reconfigure_port()


class StuckPort(SimSerial):
    """A sim:// port whose writes hang once ``stuck`` is set, until ``release``."""

    def __init__(self, url: str) -> None:
        self.stuck, self.release = threading.Event(), threading.Event()
        super().__init__(url)

    def write(self, b: bytes, /) -> int | None:  # type: ignore[override]
        if self.stuck.is_set():
            self.release.wait(10)
            return len(b)  # what the stuck line swallowed goes nowhere
        return super().write(b)


@pytest.fixture
def served() -> Iterator[tuple[Rfc2217Server, CountingPort]]:
    port = CountingPort(f"sim://rfc2217-{next(_names)}?addresses=1-4")
    server = Rfc2217Server(port)
    try:
        yield server, port
    finally:
        server.close()
        port.close()


def line_of(port: SimSerial) -> SimLine:
    assert port.line is not None
    return port.line


def test_a_frame_sent_through_rfc2217_reaches_the_receiver(
    served: tuple[Rfc2217Server, CountingPort],
) -> None:
    server, port = served
    assert server.url.startswith("rfc2217://127.0.0.1:")
    transport = open_transport(server.url)
    try:
        transport.write(GOTO_3)
        # The answer to a REPORT POSITION sent after the go-to is proof the go-to is in.
        transport.write(encode(1, ReportPosition()).to_bytes())
        answer = transport.read(12, timeout=3.0)
    finally:
        transport.close()
    assert line_of(port).commands(1) == [GotoPreset(3), ReportPosition()]
    assert PositionReport.from_bytes(answer).address == 1


def test_the_line_format_reaches_the_server_side_port(
    served: tuple[Rfc2217Server, CountingPort],
) -> None:
    server, port = served
    transport = open_transport(server.url, LineFormat(4800, 7, "E", 2))
    try:
        settings = (port.baudrate, port.bytesize, port.parity, port.stopbits)
    finally:
        transport.close()
    assert settings == (4800, 7, "E", 2)


def test_changing_the_read_timeout_does_not_renegotiate_the_line(
    served: tuple[Rfc2217Server, CountingPort],
) -> None:
    # pyserial's client sends baud rate and format again on every timeout set; a read
    # that waits a different time must not make the device server reprogram its UART.
    server, port = served
    transport = open_transport(server.url)
    try:
        before = port.reconfigured
        for timeout in (0.001, 0.002, 0.003, 0.0):
            assert transport.read(12, timeout) == b""
        after = port.reconfigured
    finally:
        transport.close()
    assert before > 0, "opening applied the settings"
    assert after == before


def test_the_arbiter_drives_an_rfc2217_line(served: tuple[Rfc2217Server, CountingPort]) -> None:
    server, port = served
    with BusArbiter(server.url) as bus:
        ticket = bus.submit(1, GotoPreset(3))
        assert ticket.wait(5.0) is TicketState.SENT
        asked = bus.submit(2, ReportPosition())
        assert asked.wait(5.0) is TicketState.SENT
        answer = bus.receive(12, 3.0)
        bus.close(drain=False)
    assert PositionReport.from_bytes(answer).address == 2
    assert line_of(port).commands(1) == [GotoPreset(3)]


def test_a_write_the_server_stops_taking_fails_within_the_write_timeout() -> None:
    port = StuckPort(f"sim://rfc2217-{next(_names)}")
    server = Rfc2217Server(port)
    transport = open_transport(server.url, write_timeout=0.2)
    chunk = bytes(256 * 1024)
    try:
        port.stuck.set()
        started = time.monotonic()
        with pytest.raises(PortLostError, match=r"timed out") as info:
            # Socket buffers take a few MB on loopback before a write blocks.
            for _ in range(400):
                transport.write(chunk)
        elapsed = time.monotonic() - started
    finally:
        port.release.set()
        transport.close()
        server.close()
        port.close()
    assert server.url in str(info.value)
    # Unbounded, the write would wait for the 5 s pyserial connects with, or forever.
    assert elapsed < 2.5


def test_the_server_serves_one_client_after_another(
    served: tuple[Rfc2217Server, CountingPort],
) -> None:
    server, port = served
    for _ in range(2):
        transport = open_transport(server.url)
        try:
            transport.write(GOTO_3)
            transport.write(encode(1, ReportPosition()).to_bytes())
            assert len(transport.read(12, timeout=3.0)) == 12
        finally:
            transport.close()
    assert line_of(port).commands(1).count(GotoPreset(3)) == 2
