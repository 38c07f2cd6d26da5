"""An RFC 2217 device server in front of a simulated line (a ``sim://`` port).

A controller opens ``Rfc2217Server.url`` (``rfc2217://127.0.0.1:N``) as it would a
networked serial device server; pyserial's :class:`serial.rfc2217.PortManager` does the
Telnet and COM-PORT-OPTION side, so line settings the controller asks for reach the
port (the line takes frames sent at other than 9600 8N1 as garbage). One
client at a time, as a device server serves one; a second waits for the first to go.

Two threads move the bytes: one waits in ``select`` on the sockets (and a wake pipe,
so :meth:`Rfc2217Server.close` ends it at once), one blocks in the port's ``read``
until the port has answers or is closed. No polling.
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading
from types import TracebackType
from typing import Any

import serial
from serial.rfc2217 import PortManager

from scheduler.sim.protocol_sim import Serial as SimSerial

_CHUNK = 4096


class _Connection:
    """The client socket as PortManager's ``connection`` (it only calls ``write``).

    Both threads write to it (negotiation replies, answers), so writes take a lock."""

    def __init__(self, client: socket.socket) -> None:
        self.client = client
        self._lock = threading.Lock()

    def write(self, data: bytes) -> None:
        # A client gone mid-answer is the network thread's business: it sees the close.
        with self._lock, contextlib.suppress(OSError):
            self.client.sendall(data)


class Rfc2217Server:
    """Serve ``port`` (an open ``sim://`` port) over RFC 2217 on ``host``:``port_number``
    (0 picks a free port). The port is the caller's: closing the server leaves it open,
    its reads made blocking (``timeout = None``)."""

    def __init__(self, port: SimSerial, host: str = "127.0.0.1", port_number: int = 0) -> None:
        self._port = port
        port.timeout = None
        self._listener = socket.create_server((host, port_number))
        self._wake_r, self._wake_w = socket.socketpair()
        self._closed = threading.Event()
        self._lock = threading.Lock()  # guards the client, seen by both threads
        self._client: _Connection | None = None
        self._manager: PortManager | None = None
        bound_host, bound_port = self._listener.getsockname()[:2]
        self.url = f"rfc2217://{bound_host}:{bound_port}"
        self._threads = [
            threading.Thread(target=self._network_loop, name="rfc2217-net", daemon=True),
            threading.Thread(target=self._port_loop, name="rfc2217-port", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    def close(self) -> None:
        """Stop serving and drop the client; waits for both threads."""
        if self._closed.is_set():
            return
        self._closed.set()
        self._wake_w.send(b"x")
        self._port.cancel_read()
        for thread in self._threads:
            thread.join(5)
        for sock in (self._listener, self._wake_r, self._wake_w):
            sock.close()

    def __enter__(self) -> Rfc2217Server:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # -- network -> port -----------------------------------------------------------

    def _network_loop(self) -> None:
        while not self._closed.is_set():
            client = self._client
            watched: list[Any] = [
                self._wake_r,
                client.client if client is not None else self._listener,
            ]
            ready, _, _ = select.select(watched, [], [])
            if self._wake_r in ready:
                break
            if client is None:
                self._accept()
                continue
            try:
                data = client.client.recv(_CHUNK)
            except OSError:
                data = b""
            if not data:
                self._drop()
                continue
            manager = self._manager
            assert manager is not None
            payload = b"".join(manager.filter(data))
            if payload:
                self._port.write(payload)
        self._drop()

    def _accept(self) -> None:
        sock, _ = self._listener.accept()
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Connection(sock)
        # PortManager opens the Telnet negotiation by writing to the client at once.
        manager = PortManager(self._port, client)  # type: ignore[arg-type]
        with self._lock:
            self._client, self._manager = client, manager

    def _drop(self) -> None:
        with self._lock:
            client, self._client, self._manager = self._client, None, None
        if client is not None:
            client.client.close()

    # -- port -> network -----------------------------------------------------------

    def _port_loop(self) -> None:
        while not self._closed.is_set():
            try:
                # A blocking read of one byte, then whatever else has come with it:
                # close() ends the wait with cancel_read.
                data = self._port.read(1)
                if data:
                    data += self._port.read(self._port.in_waiting)
            except serial.SerialException:
                break
            if not data:
                continue
            with self._lock:
                # Answers while no client is connected have nobody to go to, as on a line.
                client, manager = self._client, self._manager
            if client is not None and manager is not None:
                client.write(b"".join(manager.escape(data)))
