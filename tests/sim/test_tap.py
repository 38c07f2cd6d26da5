"""The tap: every byte a served line receives, copied to every client, read-only, and
never waiting for a slow client. In-process, behind a pty (the CLI tests run it as a
process with monitors)."""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from scheduler.clock import SystemClock
from scheduler.errors import TransportError
from scheduler.protocol import GotoPreset, Stop, encode
from scheduler.sim.line import SimLine
from scheduler.sim.serve import PtyEndpoint, serve
from scheduler.sim.tap import Tap, open_tap

pytestmark = pytest.mark.slow

GOTO = encode(2, GotoPreset(3)).to_bytes()
STOP_50 = encode(50, Stop()).to_bytes()  # no receiver there: the line only counts it
_WAIT_S = 5.0


class Notes:
    """What the tap said, collected on the serving thread; waits end on a new note."""

    def __init__(self) -> None:
        self.said: list[str] = []
        self._arrived = threading.Condition()

    def __call__(self, text: str) -> None:
        with self._arrived:
            self.said.append(text)
            self._arrived.notify_all()

    def wait(self, fragment: str, count: int = 1) -> None:
        with self._arrived:
            found = self._arrived.wait_for(
                lambda: sum(fragment in n for n in self.said) >= count, _WAIT_S
            )
        assert found, f"no {count} note(s) with {fragment!r} in {self.said}"


@contextmanager
def serving(line: SimLine, tap: Tap) -> Iterator[int]:
    """Serve ``line`` on a pty with ``tap``; yields a descriptor writing into the pty."""
    endpoint = PtyEndpoint(lambda text: None)
    stop = threading.Event()
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    worker = threading.Thread(
        target=serve,
        args=(line, endpoint),
        kwargs={
            "clock": SystemClock(),
            "stop_requested": stop.is_set,
            "wake_fd": wake_r,
            "tap": tap,
        },
    )
    worker.start()
    controller = os.open(endpoint.url, os.O_RDWR | os.O_NOCTTY)
    try:
        yield controller
    finally:
        stop.set()
        os.write(wake_w, b"x")
        worker.join(timeout=_WAIT_S)
        os.close(controller)
        endpoint.close()
        tap.close()
        os.close(wake_r)
        os.close(wake_w)
    assert not worker.is_alive(), "serve returns once asked to stop"


def connect(tap: Tap, *, receive_buffer: int | None = None) -> socket.socket:
    host, port = tap.where.removeprefix("tcp://").rsplit(":", 1)
    client = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if receive_buffer is not None:
        # Before connect, so that the window the tap sees is small from the start.
        client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
    client.settimeout(_WAIT_S)
    client.connect((host, int(port)))
    return client


def receive(client: socket.socket, size: int) -> bytes:
    data = bytearray()
    while len(data) < size:
        chunk = client.recv(size - len(data))
        assert chunk, f"the tap closed after {len(data)} of {size} byte(s)"
        data.extend(chunk)
    return bytes(data)


@pytest.mark.parametrize(
    ("url", "why"),
    [
        ("socket://127.0.0.1:0", "the tap listens: tcp://, as --port"),
        ("tcp://127.0.0.1", "no port number"),
        ("tcp://:5000", "no host"),
        ("tcp://127.0.0.1:70000", "port out of range"),
    ],
)
def test_bad_tap_urls_say_what_is_expected(url: str, why: str) -> None:
    with pytest.raises(TransportError, match=r"--tap .*expected tcp://HOST:PORT"):
        open_tap(url, lambda text: None)


def test_a_tap_port_in_use_is_a_transport_error() -> None:
    with socket.create_server(("127.0.0.1", 0)) as taken:
        number = taken.getsockname()[1]
        with pytest.raises(TransportError, match=f"cannot listen for the tap on .*:{number}"):
            open_tap(f"tcp://127.0.0.1:{number}", lambda text: None)


def test_every_client_gets_every_byte_the_line_receives() -> None:
    notes = Notes()
    line = SimLine(range(1, 5))
    tap = open_tap("tcp://127.0.0.1:0", notes)
    assert tap.url == "socket://" + tap.where.removeprefix("tcp://")
    # Garbage and a frame cut across two writes: the tap copies bytes, not frames.
    sent = [b"\x55" + GOTO[:3], GOTO[3:] + STOP_50]
    with serving(line, tap) as controller:
        first, second = connect(tap), connect(tap)
        notes.wait("on the tap", 2)
        for chunk in sent:
            os.write(controller, chunk)
        whole = b"".join(sent)
        got = [receive(first, len(whole)), receive(second, len(whole))]
        first.close()
        second.close()
        notes.wait("left", 2)
    assert got == [whole, whole]
    assert (line.stats().frames, line.stats().garbage_bytes) == (2, 1)
    assert line.commands(2) == [GotoPreset(3)]


def test_the_tap_is_read_only() -> None:
    notes = Notes()
    line = SimLine(range(1, 5))
    tap = open_tap("tcp://127.0.0.1:0", notes)
    with serving(line, tap) as controller:
        client = connect(tap)
        notes.wait("on the tap")
        client.sendall(encode(3, GotoPreset(9)).to_bytes())
        notes.wait("read-only")
        os.write(controller, GOTO)
        heard = receive(client, len(GOTO))
        client.close()
    assert heard == GOTO, "a client's own bytes do not come back either"
    assert [r.address for r in line.received] == [2], "nothing from the tap reached the line"


def test_a_client_that_never_reads_is_dropped_and_holds_up_nothing() -> None:
    notes = Notes()
    line = SimLine(range(1, 5))
    tap = open_tap("tcp://127.0.0.1:0", notes, limit=4096)
    frames = 20_000  # 160 kB: well over a stalled client's socket buffers and the limit
    whole = STOP_50 * frames
    heard = bytearray()

    def read_all(client: socket.socket) -> None:
        heard.extend(receive(client, len(whole)))

    with serving(line, tap) as controller:
        stalled = connect(tap, receive_buffer=4096)
        reader = connect(tap)
        notes.wait("on the tap", 2)
        reading = threading.Thread(target=read_all, args=(reader,))
        reading.start()
        started = time.monotonic()
        for at in range(0, len(whole), 4096):
            os.write(controller, whole[at : at + 4096])
        reading.join(_WAIT_S)
        notes.wait("dropped tap client")
        took = time.monotonic() - started
        stalled.close()
        reader.close()
    assert len(heard) == len(whole) and bytes(heard) == whole, "the reading client missed nothing"
    assert line.stats().frames == frames, "the line took in every frame"
    assert (tap.served, tap.dropped) == (2, 1)
    drop = next(n for n in notes.said if "dropped" in n)
    assert "4096-byte buffer" in drop and "the line goes on" in drop
    assert took < _WAIT_S
