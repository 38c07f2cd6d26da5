"""A TCP proxy in front of a server that a test can freeze, as a server that hangs.

::

    client --> 127.0.0.1:port (the proxy) --> upstream (host, port)

Every accepted connection gets a connection of its own to ``upstream`` and two
forwarding threads, one per direction. :meth:`TcpProxy.freeze` stops forwarding in
both directions and keeps every connection open: the client's bytes are taken in
(the kernel acknowledges them, as a stopped server's kernel does) but reach nobody, no
answer comes back, and no connection ends, so the client hangs as with a frozen
server rather than seeing a reset or a refusal. Connections accepted while frozen hang
the same way. :meth:`TcpProxy.thaw` lets everything held through, in order.
:meth:`TcpProxy.close` ends every connection and stops listening.

Unlike ``Link`` in ``tests/engine/test_lease.py``, which cuts a link (the sockets
close), nothing here ever closes before :meth:`close`.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from types import TracebackType

__all__ = ["TcpProxy"]

_CHUNK = 65536


class TcpProxy:
    """Forwards ``127.0.0.1:<ephemeral>`` to ``upstream`` until :meth:`close`."""

    def __init__(self, upstream: tuple[str, int], host: str = "127.0.0.1") -> None:
        self.upstream = upstream
        self._server = socket.create_server((host, 0))
        self.host = host
        self.port: int = self._server.getsockname()[1]
        self._gate = threading.Condition()
        self._frozen = False
        self._closed = False
        self._sending = 0  # forwarding threads inside a send right now
        self._sockets: list[socket.socket] = []
        #: monotonic time of the last :meth:`freeze` and :meth:`thaw` (None: not yet)
        self.frozen_at: float | None = None
        self.thawed_at: float | None = None
        self._acceptor = threading.Thread(target=self._accept, name="tcpproxy-accept", daemon=True)
        self._acceptor.start()

    # control ----------------------------------------------------------------------

    @property
    def frozen(self) -> bool:
        with self._gate:
            return self._frozen

    @property
    def connections(self) -> int:
        """Client connections accepted so far (each has an upstream one too)."""
        with self._gate:
            return len(self._sockets) // 2

    def freeze(self) -> float:
        """Stop forwarding; returns (monotonic) once no byte is on its way through."""
        with self._gate:
            self._frozen = True
            while self._sending:
                self._gate.wait()
            self.frozen_at = time.monotonic()
            return self.frozen_at

    def thaw(self) -> float:
        """Forward again, what was held first; returns the monotonic time of the thaw."""
        with self._gate:
            self._frozen = False
            self.thawed_at = time.monotonic()
            self._gate.notify_all()
            return self.thawed_at

    def close(self) -> None:
        """End every connection (both sides see it closed) and stop listening."""
        with self._gate:
            self._closed = True
            self._gate.notify_all()
            sockets, self._sockets = self._sockets, []
        with contextlib.suppress(OSError):
            self._server.shutdown(socket.SHUT_RDWR)  # wakes the accepting thread
        self._server.close()
        for sock in sockets:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()
        self._acceptor.join(2.0)

    def __enter__(self) -> TcpProxy:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        self.close()

    # forwarding -------------------------------------------------------------------

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self._server.accept()
            except OSError:
                return  # closed
            try:
                upstream = socket.create_connection(self.upstream, timeout=5.0)
            except OSError:
                client.close()  # nothing to forward to: the client sees it refused
                continue
            upstream.settimeout(None)
            with self._gate:
                if self._closed:
                    client.close()
                    upstream.close()
                    return
                self._sockets += [client, upstream]
            for src, dst, name in ((client, upstream, "up"), (upstream, client, "down")):
                threading.Thread(
                    target=self._pipe, args=(src, dst), name=f"tcpproxy-{name}", daemon=True
                ).start()

    def _pipe(self, src: socket.socket, dst: socket.socket) -> None:
        """Copy ``src`` to ``dst``; a chunk read while frozen is held until the thaw."""
        try:
            while True:
                with self._gate:
                    while self._frozen and not self._closed:
                        self._gate.wait()  # frozen: take in nothing more either
                    if self._closed:
                        return
                data = src.recv(_CHUNK)
                with self._gate:
                    while self._frozen and not self._closed:
                        self._gate.wait()
                    if self._closed:
                        return
                    self._sending += 1
                try:
                    if data:
                        dst.sendall(data)
                    else:
                        # The other end closed its side: pass the half-close on.
                        with contextlib.suppress(OSError):
                            dst.shutdown(socket.SHUT_WR)
                finally:
                    with self._gate:
                        self._sending -= 1
                        self._gate.notify_all()
                if not data:
                    return
        except OSError:
            return  # closed under us
