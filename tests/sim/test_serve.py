"""Serving a line on a pty and on TCP, in-process (the CLI tests run it as a process)."""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
import serial

from scheduler.clock import SystemClock
from scheduler.errors import TransportError
from scheduler.protocol import PositionReport, ReportPosition, SavePreset, encode
from scheduler.sim.line import SimLine
from scheduler.sim.serve import PtyEndpoint, TcpEndpoint, open_endpoint, serve


@pytest.mark.parametrize(
    ("port", "why"),
    [
        ("tty", "neither pty nor a URL"),
        ("udp://127.0.0.1:5000", "only tcp"),
        ("tcp://127.0.0.1", "no port number"),
        ("tcp://:5000", "no host"),
        ("tcp://127.0.0.1:99999", "port out of range"),
        ("tcp://127.0.0.1:50/x", "a path is not part of it"),
    ],
)
def test_bad_ports_say_what_is_expected(port: str, why: str) -> None:
    with pytest.raises(TransportError, match="expected 'pty' or tcp://HOST:PORT"):
        open_endpoint(port, lambda text: None)


@contextmanager
def serving(line: SimLine, endpoint: PtyEndpoint | TcpEndpoint) -> Iterator[None]:
    stop = threading.Event()
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    worker = threading.Thread(
        target=serve,
        args=(line, endpoint),
        kwargs={"clock": SystemClock(), "stop_requested": stop.is_set, "wake_fd": wake_r},
    )
    worker.start()
    try:
        yield
    finally:
        stop.set()
        os.write(wake_w, b"x")
        worker.join(timeout=5)
        endpoint.close()
        os.close(wake_r)
        os.close(wake_w)
    assert not worker.is_alive(), "serve returns once asked to stop"


@pytest.mark.slow
def test_pty_carries_frames_and_answers() -> None:
    line = SimLine(range(1, 9))
    endpoint = open_endpoint("pty", lambda text: None)
    assert isinstance(endpoint, PtyEndpoint) and endpoint.url.startswith("/dev/")
    with serving(line, endpoint):
        port = serial.serial_for_url(endpoint.url, timeout=3)
        port.write(encode(2, SavePreset(1)).to_bytes() + encode(2, ReportPosition()).to_bytes())
        answer = port.read(12)
        port.close()
        # Reopening works: the simulator keeps its own end open.
        again = serial.serial_for_url(endpoint.url, timeout=3)
        again.write(encode(3, ReportPosition()).to_bytes())
        second = again.read(12)
        again.close()
    assert PositionReport.from_bytes(answer).address == 2
    assert PositionReport.from_bytes(second).address == 3
    assert 1 in line.state(2).presets


def _wait_for(notes: list[str], text: str, limit: float = 3.0) -> None:
    deadline = time.monotonic() + limit
    while not any(text in n for n in notes):
        assert time.monotonic() < deadline, f"no note {text!r} in {notes}"
        time.sleep(0.005)


@pytest.mark.slow
def test_tcp_serves_one_client_at_a_time() -> None:
    notes: list[str] = []
    line = SimLine(range(1, 9))
    endpoint = open_endpoint("tcp://127.0.0.1:0", notes.append)
    assert isinstance(endpoint, TcpEndpoint) and endpoint.url.startswith("socket://127.0.0.1:")
    host, port_text = endpoint.url.removeprefix("socket://").split(":")
    with serving(line, endpoint):
        first = serial.serial_for_url(endpoint.url, timeout=3)
        first.write(encode(1, ReportPosition()).to_bytes())
        answer = first.read(12)
        # Refused at connect, not accepted and closed: a writer that got in would
        # believe its first frames reached the line.
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection((host, int(port_text)), timeout=3)
        with pytest.raises(serial.SerialException, match="Connection refused"):
            serial.serial_for_url(endpoint.url, timeout=3)
        first.close()
        _wait_for(notes, "client disconnected")
        third = serial.serial_for_url(endpoint.url, timeout=3)
        third.write(encode(4, ReportPosition()).to_bytes())
        later = third.read(12)
        third.close()
    assert PositionReport.from_bytes(answer).address == 1
    assert PositionReport.from_bytes(later).address == 4
    assert line.stats().frames == 2, "nothing from the refused clients reached the line"


def test_tcp_port_in_use_is_a_transport_error() -> None:
    with socket.create_server(("127.0.0.1", 0)) as taken:
        number = taken.getsockname()[1]
        with pytest.raises(TransportError, match=f"cannot listen on tcp://127.0.0.1:{number}"):
            open_endpoint(f"tcp://127.0.0.1:{number}", lambda text: None)
