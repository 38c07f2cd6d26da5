"""The API's child process: uvicorn serving :func:`scheduler.api.app.build_app`.

Run by :class:`scheduler.api.server.ApiServer` as ``python -m scheduler.api.child
LISTEN_FD CONN_FD SETTINGS`` (SETTINGS a JSON object): it serves on the listening
socket the engine bound, and reaches the engine's target over ``CONN_FD``
(:mod:`.bridge`). uvicorn runs with the connection gate (:mod:`.gate`) as its HTTP
protocol, no lifespan, no access log and no proxy headers (a client's
``X-Forwarded-For`` must not name the actor's address), and no signal handlers of
its own: the child ends when the engine says stop, or when the engine's end of the
wire closes (the engine is gone), and SIGTERM and SIGINT end it at once.

Its log records at or above the level the engine gave go to the engine, which logs
them as its own (the engine's handlers and format); nothing is printed here but a
failure before the wire is up.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import signal
import socket
import sys
import threading
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import uvicorn

from scheduler.api.app import build_app
from scheduler.api.bridge import RemoteTarget, remote_target
from scheduler.api.gate import GateState, gate_for
from scheduler.api.share import StatusShare
from scheduler.clock import SystemClock
from scheduler.engine.control import LISTEN_BACKLOG

# Below the engine: when a bus thread wakes to send a frame it gets a core at once,
# the HTTP stack waits (bench/api.py).
NICE = 10
GRACE_S = 1  # uvicorn's graceful shutdown: what a command still running is given


class _Forward(logging.Handler):
    """Sends each record to the engine."""

    def __init__(self, target: RemoteTarget, level: int) -> None:
        super().__init__(level)
        self._target = target

    def emit(self, record: logging.LogRecord) -> None:
        try:
            exc_text = _FORMAT.formatException(record.exc_info) if record.exc_info else None
            message = record.getMessage()
        except Exception:
            self.handleError(record)
            return
        self._target.send(("log", record.levelno, record.name, message, exc_text))


_FORMAT = logging.Formatter()


class _Uvicorn(uvicorn.Server):
    """Ends the live streams first when it goes down, and closes the connections the
    gate refused (uvicorn does not know of them)."""

    def __init__(
        self,
        config: uvicorn.Config,
        gate: GateState,
        stopping: asyncio.Event,
        ready: Callable[[bool], None],
    ) -> None:
        super().__init__(config)
        self._gate, self._stopping, self._ready = gate, stopping, ready

    def install_signal_handlers(self) -> None:
        pass  # the engine ends this process; see the module

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        try:
            await super().startup(sockets)
        finally:
            self._ready(self.started)

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        self._stopping.set()
        for member in list(self._gate.members):
            if member.transport is not None and member not in self.server_state.connections:
                member.transport.close()
        await super().shutdown(sockets)


def serve(listen_fd: int, conn_fd: int, settings: dict[str, Any]) -> int:
    conn = Connection(conn_fd)
    server: _Uvicorn | None = None

    def stop() -> None:
        if server is not None:
            server.should_exit = True

    target = remote_target(conn, list(settings["optional"]), stop)
    root = logging.getLogger()
    root.setLevel(int(settings["log_level"]))
    root.addHandler(_Forward(target, int(settings["log_level"])))
    reader = threading.Thread(target=target.read, name="control-bridge", daemon=True)
    sock = socket.socket(fileno=listen_fd)
    clock = SystemClock()
    # With the engine's own clock (a test's), the engine's share alone decides how old
    # an answer may be; else this side keeps it as long as the engine's does.
    share = StatusShare(target.status_bytes, bytes, clock, float(settings["status_max_age"]))
    gate = GateState(
        settings["token"], int(settings["max_connections"]), settings["request_timeout"], clock
    )
    stopping = asyncio.Event()
    app = build_app(
        target,
        share,
        token=settings["token"],
        stopping=stopping,
        live_poll_s=float(settings["live_poll_s"]),
        live_heartbeat_s=float(settings["live_heartbeat_s"]),
        console=None if settings["console"] is None else Path(settings["console"]),
        with_console=settings["console"] is not None,
    )
    config = uvicorn.Config(
        app,
        http=gate_for(gate),
        ws="none",
        lifespan="off",
        loop="asyncio",
        interface="asgi3",
        log_config=None,
        access_log=False,
        proxy_headers=False,
        server_header=False,
        backlog=LISTEN_BACKLOG,
        timeout_keep_alive=max(1, round(settings["request_timeout"])),
        timeout_graceful_shutdown=GRACE_S,
    )

    def ready(started: bool) -> None:
        target.send(("ready",) if started else ("failed", "uvicorn did not start"))

    server = _Uvicorn(config, gate, stopping, ready)
    reader.start()
    server.run(sockets=[sock])
    return 0


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGTERM, lambda *_: os._exit(0))
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C reaches the engine, which stops us
    listen_fd, conn_fd, settings = int(argv[0]), int(argv[1]), json.loads(argv[2])
    with contextlib.suppress(OSError):
        os.nice(NICE)
    return serve(listen_fd, conn_fd, settings)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
