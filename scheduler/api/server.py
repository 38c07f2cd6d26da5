"""uvicorn on its own thread, serving :func:`scheduler.api.app.build_app`.

The socket is bound here, in the caller's thread, so that an address in use is a
:class:`ControlError` from :meth:`ApiServer.start`, not a log line from another
thread. uvicorn then runs its own event loop on the thread ``control-api`` (it
installs no signal handlers off the main thread), with the connection gate
(:mod:`.gate`) as its HTTP protocol, no lifespan, no access log and no proxy headers
(a client's ``X-Forwarded-For`` must not name the actor's address).

:meth:`ApiServer.stop` ends the live streams, asks uvicorn to exit and waits for the
thread: about 0.2 s (uvicorn looks at its exit flag every 0.1 s, then closes the
connections); commands still running on worker threads are given
``GRACE_S`` before uvicorn cancels them.

The bus must not pay for the API (bench/api.py: tour-frame lateness with and without
200 clients asking for the status back to back). Under that load each request leaves
objects that live as long as it does and get promoted, which brings a full garbage
collection every few seconds; a full pass over the engine's heap held the interpreter
lock, and so every bus thread, 90-160 ms (gc callbacks, one run). So the heap built
before the first server starts is frozen (``gc.freeze``, after a collection): frozen
objects are not traversed, and full passes fell to a few ms of CPU.

Tried and left out, for no gain that showed through the noise of a shared 2-vCPU
machine: the event loop's thread at a lower CPU priority (a thread holding the
interpreter lock and preempted stalls every thread), and a cap on requests a second.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import socket
import threading

import uvicorn

from scheduler.api.app import build_app
from scheduler.api.gate import GateState, gate_for
from scheduler.api.share import StatusShare
from scheduler.clock import Clock
from scheduler.engine.control import (
    LISTEN_BACKLOG,
    STATUS_MAX_AGE_S,
    ControlTarget,
    encode,
)
from scheduler.errors import ControlError

GRACE_S = 1  # uvicorn's graceful shutdown: what a command still running is given
_frozen = threading.Event()


def _freeze_heap() -> None:
    """Once a process (see the module): collect what is garbage now, freeze the rest."""
    if not _frozen.is_set():
        _frozen.set()
        gc.collect()
        gc.freeze()


class _Uvicorn(uvicorn.Server):
    """Says when it is up, ends the live streams first when it goes down, and closes the
    connections the gate refused (uvicorn does not know of them)."""

    def __init__(self, config: uvicorn.Config, gate: GateState, stopping: asyncio.Event):
        super().__init__(config)
        self.ready = threading.Event()
        self._gate, self._stopping = gate, stopping

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        try:
            await super().startup(sockets)
        finally:
            self.ready.set()

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        self._stopping.set()
        for member in list(self._gate.members):
            if member.transport is not None and member not in self.server_state.connections:
                member.transport.close()
        await super().shutdown(sockets)


class ApiServer:
    """One API server: ``start`` binds and serves on a thread, ``stop`` ends it."""

    def __init__(
        self,
        target: ControlTarget,
        host: str,
        port: int,
        *,
        token: str | None,
        max_connections: int,
        request_timeout: float,
        clock: Clock,
    ) -> None:
        self._host, self._port = host, port
        self.share = StatusShare(target.status, encode, clock, STATUS_MAX_AGE_S)
        self.gate = GateState(token, max_connections, request_timeout, clock)
        self._stopping = asyncio.Event()
        self._target, self._token = target, token
        self._request_timeout = request_timeout
        self._server: _Uvicorn | None = None
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None

    def _config(self) -> uvicorn.Config:
        app = build_app(
            self._target,
            self.share,
            token=self._token,
            stopping=self._stopping,
        )
        request_timeout = self._request_timeout
        return uvicorn.Config(
            app,
            http=gate_for(self.gate),
            ws="none",
            lifespan="off",
            loop="asyncio",
            interface="asgi3",
            log_config=None,
            access_log=False,
            proxy_headers=False,
            server_header=False,
            backlog=LISTEN_BACKLOG,
            timeout_keep_alive=max(1, round(request_timeout)),
            timeout_graceful_shutdown=GRACE_S,
        )

    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            return (self._host, self._port)
        host, port = self._sock.getsockname()[:2]
        return (str(host), int(port))

    def start(self) -> None:
        self._sock = _bind(self._host, self._port)
        server = self._server = _Uvicorn(self._config(), self.gate, self._stopping)
        _freeze_heap()
        self._thread = threading.Thread(
            target=server.run, args=([self._sock],), name="control-api", daemon=True
        )
        self._thread.start()
        server.ready.wait(5)
        if not server.started:
            self.stop(1.0)
            raise ControlError(f"the control API on {self._host}:{self._port} did not start")

    def stop(self, within: float) -> None:
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=within)
            self._thread = None
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()


def _bind(host: str, port: int) -> socket.socket:
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
        family, kind, proto, _, address = infos[0]
        sock = socket.socket(family, kind, proto)
    except OSError as err:
        raise ControlError(
            f"cannot serve the control API on {host}:{port}: {err.strerror or err}"
        ) from err
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
        sock.listen(LISTEN_BACKLOG)
        sock.setblocking(False)
    except OSError as err:
        sock.close()
        raise ControlError(
            f"cannot serve the control API on {host}:{port}: {err.strerror or err}"
        ) from err
    return sock
