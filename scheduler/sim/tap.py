"""A read-only tap on a served line: every byte the line receives, copied to every
client connected to a TCP port.

A monitor watches a simulated line through the tap (``bbv monitor --port
tcp://HOST:N``) without taking the line's own port from the controller, as a second
RS422 receiver wired across the transmit pair would on a real site. Any number of
clients may read at once; what they send is read and thrown away, so nothing from a
tap reaches the line.

The tap never holds up the line: sockets are non-blocking, and what a client has not
yet taken waits in a buffer of its own of at most ``limit`` bytes. A client that falls
further behind is disconnected and the drop is reported; the others, and the line,
go on. (Dropping the client rather than the bytes it missed: a monitor that lost bytes
in the middle of a stream would print frames that never were.)

:class:`Tap` is driven by the loop in :mod:`scheduler.sim.serve`: it gives the
descriptors to wait on (:meth:`Tap.fds`, :meth:`Tap.writers`) and is told which are
ready (:meth:`Tap.service`).
"""

from __future__ import annotations

import contextlib
import socket
import urllib.parse
from collections.abc import Callable, Collection
from dataclasses import dataclass, field

from scheduler.errors import TransportError

NoteFn = Callable[[str], None]
#: What a client may fall behind by before it is dropped, on top of what its socket
#: buffers hold. The line carries at most 960 bytes/s at 9600 8N1: about a minute.
DEFAULT_LIMIT = 64 * 1024
#: The kernel's share of a client's backlog. Left alone, Linux grows a loopback
#: socket's send buffer to megabytes (2.8 MB taken in by a client that never read,
#: measured with a 4 KiB receive window), an hour of the line that the limit never sees.
_SEND_BUFFER = 16 * 1024
_READ_CHUNK = 4096
_BACKLOG = 16
TAP_FORM = "tcp://HOST:PORT (e.g. tcp://127.0.0.1:0 for a free port)"


def parse_tcp_url(text: str, expected: str, what: str = "port") -> tuple[str, int]:
    """The host and port of ``tcp://HOST:PORT``; TransportError saying ``expected``."""
    parts = urllib.parse.urlsplit(text)
    if parts.scheme != "tcp":
        raise TransportError(f"{what} {text!r}: expected {expected}")
    try:
        number = parts.port
    except ValueError as err:
        raise TransportError(f"{what} {text!r}: {err}; expected {expected}") from err
    if not parts.hostname or number is None or parts.path not in ("", "/"):
        raise TransportError(f"{what} {text!r}: expected {expected}")
    return parts.hostname, number


def tcp_where(host: str, port: int) -> str:
    """``tcp://HOST:PORT``, with an IPv6 host in brackets."""
    shown = f"[{host}]" if ":" in host else host
    return f"tcp://{shown}:{port}"


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    peer: str
    pending: bytearray = field(default_factory=bytearray)
    ignored: int = 0


class Tap:
    """A TCP port that copies the line's bytes to every connected client."""

    def __init__(
        self,
        host: str,
        port: int,
        note: NoteFn,
        *,
        warn: NoteFn | None = None,
        limit: int = DEFAULT_LIMIT,
    ) -> None:
        self._note = note
        self._warn = warn or note
        self._limit = limit
        self._clients: dict[int, _Client] = {}
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        try:
            self._listener = socket.create_server((host, port), family=family, backlog=_BACKLOG)
        except OSError as err:
            raise TransportError(
                f"cannot listen for the tap on {tcp_where(host, port)}: {err}"
            ) from err
        self._listener.setblocking(False)
        bound_host, bound_port = self._listener.getsockname()[:2]
        #: Where the tap listens (what ``bbv monitor --port`` takes).
        self.where = tcp_where(bound_host, bound_port)
        #: The same for ``serial.serial_for_url``.
        self.url = "socket://" + self.where.removeprefix("tcp://")
        self.served = 0
        self.dropped = 0

    @property
    def clients(self) -> int:
        """How many clients are connected now."""
        return len(self._clients)

    def fds(self) -> list[int]:
        """Descriptors to wait on for reading: the listener and every client."""
        return [self._listener.fileno(), *self._clients]

    def writers(self) -> list[int]:
        """Descriptors of the clients with bytes still to take."""
        return [fd for fd, client in self._clients.items() if client.pending]

    def service(self, readable: Collection[int], writable: Collection[int]) -> None:
        """Accept, read (and throw away) and send on what ``select`` found ready."""
        if self._listener.fileno() in readable:
            self._accept()
        for fd in list(self._clients):
            client = self._clients.get(fd)
            if client is not None and fd in readable:
                self._read(client)
            client = self._clients.get(fd)
            if client is not None and fd in writable:
                self._flush(client)

    def publish(self, data: bytes) -> None:
        """Copy ``data`` to every client, never waiting for one."""
        if not data:
            return
        for fd, client in list(self._clients.items()):
            client.pending.extend(data)
            self._flush(client)
            if self._clients.get(fd) is client and len(client.pending) > self._limit:
                self.dropped += 1
                self._remove(
                    client,
                    f"dropped tap client {client.peer}: it fell {len(client.pending)} byte(s) "
                    f"behind (more than the tap's {self._limit}-byte buffer); the line goes on",
                    self._warn,
                )

    def close(self) -> None:
        for client in list(self._clients.values()):
            with contextlib.suppress(OSError):
                client.sock.close()
        self._clients.clear()
        with contextlib.suppress(OSError):
            self._listener.close()

    # -- inside ----------------------------------------------------------------

    def _accept(self) -> None:
        # Several monitors may have connected since the last wait: take them all.
        while True:
            try:
                conn, peer = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as err:
                self._warn(f"tap: cannot accept a client: {err}")
                return
            conn.setblocking(False)
            # Frames are 8 bytes: sent at once, a monitor stamps them close to when
            # the line took them in, not when Nagle's algorithm lets them go.
            with contextlib.suppress(OSError):
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _SEND_BUFFER)
            client = _Client(conn, f"{peer[0]}:{peer[1]}")
            self._clients[conn.fileno()] = client
            self.served += 1
            self._note(f"tap client connected from {client.peer} ({self.clients} on the tap)")

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(_READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as err:
            self._remove(client, f"tap client {client.peer} failed: {err}", self._note)
            return
        if not data:
            self._remove(client, f"tap client {client.peer} left", self._note)
            return
        if not client.ignored:
            self._note(
                f"tap client {client.peer} sent bytes; the tap is read-only, "
                "nothing it sends reaches the line"
            )
        client.ignored += len(data)

    def _flush(self, client: _Client) -> None:
        if not client.pending:
            return
        try:
            sent = client.sock.send(client.pending)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as err:
            self._remove(client, f"tap client {client.peer} failed: {err}", self._note)
            return
        del client.pending[:sent]

    def _remove(self, client: _Client, why: str, say: NoteFn) -> None:
        self._clients.pop(client.sock.fileno(), None)
        with contextlib.suppress(OSError):
            client.sock.close()
        say(why)


def open_tap(
    url: str, note: NoteFn, *, warn: NoteFn | None = None, limit: int = DEFAULT_LIMIT
) -> Tap:
    """The tap for ``--tap tcp://HOST:PORT`` (port 0 picks a free one)."""
    host, port = parse_tcp_url(url, TAP_FORM, "--tap")
    return Tap(host, port, note, warn=warn, limit=limit)
