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

import contextlib
import json
import logging
import os
import socket
import subprocess
import sys
import threading
from multiprocessing.connection import Connection
from typing import Any

from scheduler.api.bridge import EngineSide, capabilities
from scheduler.api.share import StatusShare
from scheduler.clock import Clock, SystemClock
from scheduler.engine.control import (
    LISTEN_BACKLOG,
    STATUS_MAX_AGE_S,
    ControlTarget,
    encode,
)
from scheduler.errors import ControlError

START_WITHIN_S = 10.0  # the child imports FastAPI and uvicorn: ~0.3-0.6 s, more when loaded
log = logging.getLogger("scheduler.engine.control")


class ApiServer:
    """One API server: ``start`` binds and starts the child, ``stop`` ends it."""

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
        self._settings: dict[str, Any] = {
            "token": token,
            "max_connections": max_connections,
            "request_timeout": request_timeout,
            "optional": capabilities(target),
            "status_max_age": STATUS_MAX_AGE_S if isinstance(clock, SystemClock) else 0.0,
        }
        self._target = target
        self._sock: socket.socket | None = None
        self._bridge: EngineSide | None = None
        self._child: subprocess.Popen[bytes] | None = None
        self._lock = threading.Lock()

    @property
    def address(self) -> tuple[str, int]:
        if self._sock is None:
            return (self._host, self._port)
        host, port = self._sock.getsockname()[:2]
        return (str(host), int(port))

    def start(self) -> None:
        self._sock = _bind(self._host, self._port)
        ours, theirs = socket.socketpair()
        settings = {**self._settings, "log_level": log.getEffectiveLevel()}
        try:
            self._child = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "scheduler.api.child",
                    str(self._sock.fileno()),
                    str(theirs.fileno()),
                    json.dumps(settings),
                ],
                pass_fds=(self._sock.fileno(), theirs.fileno()),
                stdin=subprocess.DEVNULL,
                close_fds=True,
            )
        except OSError as err:
            ours.close()
            self.stop(0)
            raise ControlError(f"cannot start the control API's process: {err}") from err
        finally:
            theirs.close()
        self._bridge = EngineSide(Connection(os.dup(ours.fileno())), self._target, self.share)
        ours.close()
        self._bridge.start()
        try:
            why = self._bridge.ready.result(START_WITHIN_S)
        except TimeoutError:
            why = f"it did not serve within {START_WITHIN_S:g} s"
        if why is not None:
            self.stop(1.0)
            raise ControlError(f"the control API on {self._host}:{self._port} did not start: {why}")

    def stop(self, within: float) -> None:
        with self._lock:
            bridge, child, self._bridge, self._child = self._bridge, self._child, None, None
        if bridge is not None:
            bridge.send(("stop",))
        if child is not None:
            try:
                child.wait(within)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait(1.0)
        if bridge is not None:
            bridge.close(within)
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
