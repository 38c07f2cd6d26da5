"""uvicorn on its own thread, serving :func:`scheduler.api.app.build_app`, yielding to
the bus.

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
200 clients asking for the status back to back). Under that load the event loop is
one thread busy in Python all the time, where the thread-per-connection server's
threads blocked often; two things keep the bus's threads ahead of it:

- **the loop's thread runs at a lower CPU priority** (nice +:data:`LOOP_NICE`, Linux,
  this thread only): a bus thread waking for its slot preempts it at once instead of
  waiting out the scheduler's wake-up granularity. Its calls into the engine run on
  this server's own worker threads, started here at the caller's priority, so a
  command or a status build holding the engine's lock never runs at the lower one;
- **the heap built before the server starts is frozen** (``gc.freeze``): each request
  leaves objects that live as long as it does and are promoted, which brings full
  collections every few seconds, and a full pass over the engine's heap held the
  interpreter lock (and every thread) 90-160 ms; frozen objects are not traversed.

Measured on 2 shared vCPUs (p99 tour-frame lateness, quiet / loaded): neither
0.1 / 131 ms; freeze only 7.0 / 19 ms; both 4.0 / 9 ms (one run each, a loaded
machine: bench/api.py gives the figures of a run).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import os
import socket
import sys
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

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
LOOP_NICE = 10
# Commands that wait for the wire (up to 1 s each) or the engine's lock run at once up
# to this many; more wait their turn (the old server had a thread per connection).
WORKERS = 16
T = TypeVar("T")


_frozen = threading.Event()


def _freeze_heap() -> None:
    """Once a process (see the module): collect what is garbage now, freeze the rest."""
    if not _frozen.is_set():
        _frozen.set()
        gc.collect()
        gc.freeze()


def _lower_priority() -> None:
    """This thread only (Linux keeps a nice value per thread); elsewhere, nothing."""
    if sys.platform != "linux":
        return
    with contextlib.suppress(OSError):
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + LOOP_NICE)


class _Workers:
    """A thread pool whose threads all start now, in the caller's thread and at its
    priority (threads inherit it; started later from the loop's thread, they would
    have the lower one)."""

    def __init__(self, count: int) -> None:
        self._pool = ThreadPoolExecutor(count, thread_name_prefix="control-api-worker")
        started = threading.Barrier(count + 1)
        for _ in range(count):
            self._pool.submit(started.wait, 5)
        started.wait(5)

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        return await asyncio.get_running_loop().run_in_executor(self._pool, fn, *args)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


class _Uvicorn(uvicorn.Server):
    """Says when it is up, ends the live streams first when it goes down, and closes the
    connections the gate refused (uvicorn does not know of them)."""

    def __init__(self, config: uvicorn.Config, gate: GateState, stopping: asyncio.Event):
        super().__init__(config)
        self.ready = threading.Event()
        self._gate, self._stopping = gate, stopping

    def run(self, sockets: list[socket.socket] | None = None) -> None:
        _lower_priority()
        super().run(sockets)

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
        self._workers: _Workers | None = None
        self._request_timeout = request_timeout
        self._server: _Uvicorn | None = None
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None

    def _config(self, workers: _Workers) -> uvicorn.Config:
        app = build_app(
            self._target,
            self.share,
            token=self._token,
            stopping=self._stopping,
            offload=workers.run,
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
        self._workers = _Workers(WORKERS)
        server = self._server = _Uvicorn(self._config(self._workers), self.gate, self._stopping)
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
        if self._workers is not None:
            self._workers.close()
            self._workers = None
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
