"""Serving a simulated line to another process: on a pty, or on a TCP port.

``open_endpoint("pty")`` makes a pty pair in raw mode; a controller opens the slave
device (printed as ``Endpoint.url``) like any serial port. ``open_endpoint(
"tcp://127.0.0.1:N")`` listens like a serial device server (port 0 picks a free
one); a controller opens ``socket://HOST:N``. One TCP client at a time: while one
is connected the port does not listen, so a second client's connect is refused at
once rather than its frames going nowhere.

:func:`serve` moves bytes between the endpoint and a :class:`SimLine` and sends the
receivers' REPORT POSITION answers back; with a :class:`~scheduler.sim.tap.Tap` it
copies every byte the line receives to the tap's clients as well. It blocks in
``select`` until bytes come, a tap client can take more, the deadline passes or
``wake_fd`` becomes readable (a signal's wakeup pipe): no busy wait.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import tty
from collections.abc import Callable
from typing import Protocol

from scheduler.clock import Clock
from scheduler.errors import TransportError
from scheduler.sim.line import SimLine
from scheduler.sim.tap import Tap, parse_tcp_url, tcp_where

NoteFn = Callable[[str], None]
_READ_CHUNK = 4096
_PORT_FORMS = "'pty' or tcp://HOST:PORT (e.g. tcp://127.0.0.1:0 for a free port)"


class Endpoint(Protocol):
    """Where a controller connects: what to open, and bytes in and out."""

    #: The device path or URL a controller opens with ``serial.serial_for_url``.
    url: str
    #: Where the endpoint serves, for people (a device path or tcp://HOST:PORT).
    where: str

    def fds(self) -> list[int]:
        """File descriptors to wait on for reading."""
        ...

    def receive(self, fd: int) -> bytes:
        """Take what ``fd`` has (b"" if it carried no line bytes, e.g. an accept)."""
        ...

    def send(self, data: bytes) -> None:
        """Send answers to the controller; dropped if nobody is there to take them."""
        ...

    def close(self) -> None: ...


class PtyEndpoint:
    """A pty pair; the controller opens the slave, the simulator holds the master.

    The slave stays open here as well, so the master never reads EIO while no
    controller has the device open, and a controller may close and reopen it.
    """

    def __init__(self, note: NoteFn) -> None:
        self._note = note
        try:
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)
            self.where = self.url = os.ttyname(self._slave)
        except OSError as err:
            raise TransportError(f"cannot make a pty: {err}") from err

    def fds(self) -> list[int]:
        return [self._master]

    def receive(self, fd: int) -> bytes:
        try:
            return os.read(self._master, _READ_CHUNK)
        except BlockingIOError:
            return b""
        except OSError as err:
            raise TransportError(f"pty {self.where} failed: {err}") from err

    def send(self, data: bytes) -> None:
        try:
            os.write(self._master, data)
        except BlockingIOError:
            # Nobody reads the device and its buffer is full: the answer is lost,
            # as on a return pair with no controller listening.
            self._note(f"dropped {len(data)} answer byte(s): nobody is reading {self.where}")
        except OSError as err:
            raise TransportError(f"pty {self.where} failed: {err}") from err

    def close(self) -> None:
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class TcpEndpoint:
    """A TCP port serving one client at a time, as a serial device server set to one
    connection does: while a client is connected the port does not listen, so a second
    client's connect is refused at once (it cannot believe it reached the line), and
    listening resumes when the client leaves. Sockets are non-blocking: the loop only
    reads what ``select`` says is there."""

    def __init__(self, host: str, port: int, note: NoteFn) -> None:
        self._note = note
        self._client: socket.socket | None = None
        self._family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._listener: socket.socket | None = self._listen(host, port)
        bound_host, bound_port = self._listener.getsockname()[:2]
        self._address = (bound_host, bound_port)
        self.where = tcp_where(bound_host, bound_port)
        self.url = "socket://" + self.where.removeprefix("tcp://")

    def _listen(self, host: str, port: int) -> socket.socket:
        try:
            listener = socket.create_server((host, port), family=self._family, backlog=1)
        except OSError as err:
            raise TransportError(f"cannot listen on tcp://{host}:{port}: {err}") from err
        listener.setblocking(False)
        return listener

    def fds(self) -> list[int]:
        fds = [] if self._listener is None else [self._listener.fileno()]
        if self._client is not None:
            fds.append(self._client.fileno())
        return fds

    def receive(self, fd: int) -> bytes:
        if self._listener is not None and fd == self._listener.fileno():
            self._accept()
            return b""
        if self._client is None:
            return b""
        try:
            data = self._client.recv(_READ_CHUNK)
        except BlockingIOError:
            return b""
        except OSError as err:
            self._drop(f"client connection failed: {err}")
            return b""
        if not data:
            self._drop("client disconnected")
        return data

    def _accept(self) -> None:
        if self._listener is None:
            return
        try:
            conn, peer = self._listener.accept()
        except BlockingIOError:
            return
        if self._client is not None and not _alive(self._client):
            self._drop("client disconnected")
        if self._client is not None:
            # Only a connect that raced the first one's accept can get here.
            conn.close()
            self._note(f"refused a second client from {peer[0]}:{peer[1]} (one at a time)")
            return
        conn.setblocking(False)
        self._client = conn
        # Closing the listener also resets any connect still waiting in its backlog.
        listener, self._listener = self._listener, None
        listener.close()
        self._note(f"client connected from {peer[0]}:{peer[1]}; not listening until it leaves")

    def _drop(self, why: str) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
            self._note(why)
        if self._listener is None:
            self._listener = self._listen(*self._address)

    def send(self, data: bytes) -> None:
        if self._client is None:
            self._note(f"dropped {len(data)} answer byte(s): no client connected")
            return
        try:
            sent = self._client.send(data)
        except BlockingIOError:
            sent = 0
        except OSError as err:
            self._drop(f"client connection failed: {err}")
            return
        if sent < len(data):
            # A client that does not read its answers must not stall the line.
            self._note(f"dropped {len(data) - sent} answer byte(s): the client is not reading")

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._listener is not None:
            self._listener.close()
            self._listener = None


def _alive(client: socket.socket) -> bool:
    # A client that closed just before the next one connected must not make the
    # newcomer look like a second client.
    try:
        return client.recv(1, socket.MSG_PEEK) != b""
    except BlockingIOError:
        return True
    except OSError:
        return False


def open_endpoint(port: str, note: NoteFn) -> PtyEndpoint | TcpEndpoint:
    """The endpoint for ``--port``: ``pty`` or ``tcp://HOST:PORT``."""
    if port == "pty":
        return PtyEndpoint(note)
    host, number = parse_tcp_url(port, _PORT_FORMS)
    return TcpEndpoint(host, number, note)


def serve(
    line: SimLine,
    endpoint: Endpoint,
    *,
    clock: Clock,
    duration: float | None = None,
    stop_requested: Callable[[], bool] = lambda: False,
    wake_fd: int | None = None,
    tap: Tap | None = None,
) -> None:
    """Carry bytes between ``endpoint`` and ``line`` (and from the line's side to
    ``tap``) until ``duration`` seconds pass or ``stop_requested()`` turns true
    (checked whenever ``wake_fd``, the endpoint or the tap wakes the wait)."""
    until = None if duration is None else clock.monotonic() + duration
    while not stop_requested():
        timeout = None
        if until is not None:
            timeout = until - clock.monotonic()
            if timeout <= 0:
                return
        tapped = tap.fds() if tap is not None else []
        waiting = endpoint.fds() + tapped + ([wake_fd] if wake_fd is not None else [])
        writers = tap.writers() if tap is not None else []
        ready, writable, _ = select.select(waiting, writers, [], timeout)
        if tap is not None:
            # Before the line's bytes: a monitor whose connect is ready by now
            # connected before those bytes were written, and gets them.
            tap.service(ready, writable)
        for fd in ready:
            if fd == wake_fd:
                _drain(fd)
                continue
            if fd in tapped:
                continue
            data = endpoint.receive(fd)
            if not data:
                continue
            line.write(data)
            if tap is not None:
                tap.publish(data)
            answers = line.read()
            if answers:
                endpoint.send(answers)


def _drain(fd: int) -> None:
    try:
        while os.read(fd, _READ_CHUNK):
            pass
    except BlockingIOError:
        pass
