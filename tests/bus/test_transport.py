"""Transports through pyserial: URLs, line settings, exclusive open, errors."""

from __future__ import annotations

import contextlib
import importlib
import os
import select
import socket
from collections.abc import Iterator

import pytest
import serial

from scheduler.bus import transport as transport_module
from scheduler.bus.pacing import LineFormat
from scheduler.bus.transport import SerialTransport, is_pty, normalise_url, open_transport
from scheduler.errors import PortLostError, TransportError
from scheduler.protocol import GotoPreset, PositionReport, ReportPosition, encode
from scheduler.sim import protocol_sim
from scheduler.sim.line import get_line, reset_lines

GOTO_3 = bytes.fromhex("B0 00 00 07 00 03 BF 0B")


def test_loop_url_round_trip() -> None:
    port = open_transport("loop://")
    try:
        assert port.is_open
        port.write(GOTO_3)
        assert port.read(8, timeout=1.0) == GOTO_3
        assert port.read(8, timeout=0) == b""
    finally:
        port.close()
    assert not port.is_open


@pytest.mark.parametrize(
    ("fmt", "settings", "why"),
    [
        (LineFormat(), (9600, 8, "N", 1), "the default"),
        (LineFormat(4800, 7, "E", 2), (4800, 7, "E", 2), "every field passed through"),
        (LineFormat(19200, 8, "O", 1.5), (19200, 8, "O", 1.5), "1.5 stop bits"),
    ],
)
def test_line_format_reaches_the_port(
    fmt: LineFormat, settings: tuple[int, int, str, float], why: str
) -> None:
    port = open_transport("loop://", fmt)
    try:
        raw = port._port
        assert (raw.baudrate, raw.bytesize, raw.parity, raw.stopbits) == settings, why
    finally:
        port.close()


# (url, message, why)
OPEN_ERRORS = [
    (
        "/dev/nonexistent-bbv-port",
        "cannot open port /dev/nonexistent-bbv-port: no such device",
        "a missing device",
    ),
    (
        "foo://x",
        "cannot open port foo://x: invalid URL, protocol 'foo' not known",
        "unknown scheme",
    ),
    ("   ", "no port given", "blank"),
    ("/dev/null", "cannot open port /dev/null: not a serial device", "not a tty"),
    (
        "socket://127.0.0.1",
        "cannot open port socket://127.0.0.1: a socket:// URL needs HOST:PORT",
        "no port number",
    ),
    ("rfc2217://:4001", "cannot open port rfc2217://:4001: a rfc2217:// URL needs", "no host"),
]


def test_refused_connection_says_why_it_may_be() -> None:
    with socket.create_server(("127.0.0.1", 0)) as probe:
        number = probe.getsockname()[1]
    # Nothing listens on ``number`` now.
    with pytest.raises(TransportError) as caught:
        open_transport(f"socket://127.0.0.1:{number}")
    assert str(caught.value) == (
        f"cannot open port socket://127.0.0.1:{number}: connection refused (nothing listens "
        "there, or a device server that takes one client at a time already has one)"
    )


@pytest.mark.parametrize(("url", "message", "why"), OPEN_ERRORS)
def test_open_errors_are_one_line_naming_the_port(url: str, message: str, why: str) -> None:
    with pytest.raises(TransportError) as caught:
        open_transport(url)
    assert str(caught.value).startswith(message), why
    assert "\n" not in str(caught.value)


def test_sim_handler_package_is_registered_once() -> None:
    importlib.reload(transport_module)
    importlib.reload(transport_module)
    assert serial.protocol_handler_packages.count("scheduler.sim") == 1


def test_sim_url_opens_through_pyserial() -> None:
    reset_lines()
    port = open_transport("sim://transport-test?addresses=1-2")
    try:
        raw = port._port
        # pyserial found the handler by the URL's scheme: no special case in open_transport.
        assert isinstance(raw, protocol_sim.Serial)
        assert raw.line is get_line("transport-test")
        assert raw.line.addresses == (1, 2)
        port.write(GOTO_3)
        assert raw.line.commands(1) == [GotoPreset(3)]
        port.write(encode(2, ReportPosition()).to_bytes())
        answer = PositionReport.from_bytes(port.read(12, timeout=1.0))
        assert answer.address == 2
    finally:
        port.close()
        reset_lines()


def test_normalise_url() -> None:
    assert normalise_url("SIM://Yard") == "sim://Yard"
    assert normalise_url(" loop:// ") == "loop://"
    assert normalise_url("/dev/../dev/ttyUSB0") == "/dev/ttyUSB0"
    # A sim line is its name, whatever receivers the URL asks for.
    assert normalise_url("sim://yard?addresses=1-8") == "sim://yard"
    assert normalise_url("sim://yard/") == "sim://yard"
    assert normalise_url("sim://") == normalise_url("sim://?addresses=1-4") == "sim://default"


class _Broken:
    """Stands for a pyserial port whose device went away."""

    is_open = True
    timeout = None

    def __init__(self, error: Exception) -> None:
        self.error = error

    def write(self, data: bytes) -> int:
        raise self.error

    def read(self, size: int) -> bytes:
        raise self.error

    def close(self) -> None:
        raise serial.SerialException("close failed")


@pytest.mark.parametrize(
    ("error", "message", "why"),
    [
        (serial.SerialException("write failed: [Errno 5] Input/output error"), "lost", "EIO"),
        (serial.SerialTimeoutException("Write timeout"), "write timed out", "a stuck line"),
        (OSError(5, "Input/output error"), "input/output error", "an OSError"),
    ],
)
def test_failures_in_use_become_port_lost(error: Exception, message: str, why: str) -> None:
    port = SerialTransport(_Broken(error), "/dev/ttyUSB7")  # type: ignore[arg-type]
    with pytest.raises(PortLostError, match=message) as caught:
        port.write(GOTO_3)
    assert "/dev/ttyUSB7" in str(caught.value), why
    with pytest.raises(PortLostError):
        port.read(8, timeout=0.1)
    port.close()  # closing a vanished port is quiet


@pytest.fixture
def pty_pair() -> Iterator[tuple[int, str]]:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.close(slave)
    yield master, path
    with contextlib.suppress(OSError):  # a test may have closed it already
        os.close(master)


@pytest.mark.slow
def test_device_path_is_opened_exclusively(pty_pair: tuple[int, str]) -> None:
    _, path = pty_pair
    first = open_transport(path)
    try:
        with pytest.raises(TransportError, match=f"cannot open port {path}: in use by another"):
            open_transport(path)
    finally:
        first.close()
    open_transport(path).close()  # free again


@pytest.mark.slow
def test_pty_bytes_and_loss(pty_pair: tuple[int, str]) -> None:
    master, path = pty_pair
    port = open_transport(path)
    try:
        port.write(GOTO_3)
        assert os.read(master, 64) == GOTO_3
        os.write(master, GOTO_3)
        assert port.read(8, timeout=2.0) == GOTO_3
        os.close(master)  # the other end goes away, as an unplugged adapter would
        with pytest.raises(PortLostError, match=path):
            for _ in range(100):  # the first writes may still fit a buffer
                port.write(GOTO_3)
    finally:
        port.close()


@pytest.mark.slow
def test_a_pty_is_paced_by_the_arbiter_not_its_buffer(pty_pair: tuple[int, str]) -> None:
    # A pty's output queue drains as fast as the other side reads: it says nothing
    # about a wire, so it must not be UART-paced.
    _, path = pty_pair
    port = open_transport(path)
    try:
        assert not port.uart_paced
        assert port.out_waiting() == 0
    finally:
        port.close()


def test_network_and_loop_ports_are_paced_by_the_arbiter() -> None:
    port = open_transport("loop://")
    try:
        assert not port.uart_paced
    finally:
        port.close()


@pytest.mark.parametrize(
    ("path", "expected", "why"),
    [
        ("/dev/null", False, "a character device that is no terminal"),
        ("/dev/ptmx", True, "the pty multiplexer"),
    ],
)
def test_is_pty(path: str, expected: bool, why: str) -> None:
    if not os.path.exists(path):
        pytest.skip(f"no {path} here")
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    try:
        assert is_pty(fd, path) is expected, why
    finally:
        os.close(fd)


def test_is_pty_for_a_pty_slave(pty_pair: tuple[int, str]) -> None:
    _, path = pty_pair
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    try:
        assert is_pty(fd, path)
    finally:
        os.close(fd)


@pytest.mark.slow
def test_a_full_pty_buffer_waits_then_times_out_as_a_lost_port(
    pty_pair: tuple[int, str],
) -> None:
    # Nobody reads the other side: the non-blocking write soon takes only part of a
    # frame, or nothing; the rest waits for room in pyserial's loop, up to the timeout.
    master, path = pty_pair
    port = open_transport(path, write_timeout=0.05)
    written = 0
    try:
        with pytest.raises(PortLostError, match="write timed out"):
            for _ in range(100_000):
                port.write(GOTO_3)
                written += len(GOTO_3)
        received = b""
        while chunk := _read_ready(master):
            received += chunk
        assert len(received) >= written  # every frame that returned was taken whole
        assert received[:written] == GOTO_3 * (written // len(GOTO_3))
    finally:
        port.close()


def _read_ready(fd: int) -> bytes:
    ready, _, _ = select.select([fd], [], [], 0.05)
    return os.read(fd, 65536) if ready else b""
