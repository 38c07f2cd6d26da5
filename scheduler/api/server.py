"""The API server: a child process serving HTTP, this process answering its calls.

The engine's interpreter never runs the HTTP stack. Served in-process (uvicorn on a
thread), 200 clients asking for the status back to back kept the event loop on the
interpreter lock most of the time, and the bus's thread waited for it at each frame:
tour-frame lateness p99 rose from under 1 ms to 9-10 ms (bench/api.py). So:

- the socket is bound here, in the caller's thread, so that an address in use is a
  :class:`ControlError` from :meth:`ApiServer.start`;
- a child (``python -m scheduler.api.child``, :mod:`.child`) is handed the listening
  socket and one end of a socket pair, and runs FastAPI on uvicorn, at a lower CPU
  priority than the engine;
- this process answers the child's calls into the target over the pair
  (:mod:`.bridge`), and its records go to this process's log;
- the status is built here at most every ``STATUS_MAX_AGE_S`` (the share) and the
  child keeps each for as long, so the load costs the engine a handful of builds a
  second and nothing else.

So served, the same load left p99 at 4-6 ms against 10-14 ms in-process (three
interleaved runs each, one 2-vCPU machine), the engine's process at 6-9 % of a core
instead of 74-92 %, and 4.2-4.5 status builds a second. What is left is the
machine's: the same clients against an API in another process that the engine has no
part in cost the tours 4-147 ms at p99 in the same runs (bench/api.py's third phase).

:meth:`ApiServer.start` waits for the child to serve (it imports FastAPI and uvicorn
and builds the app: about 0.6 s on a 2-vCPU machine); :meth:`ApiServer.stop` tells
it to stop and waits (uvicorn ends the live streams, looks at its exit flag every 0.1 s, closes the
connections; a command still running is given ``GRACE_S``), then kills it if it has
not ended. The child also ends when this process does (its end of the pair closes).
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

from scheduler.api import settings as api_settings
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
KILL_MARGIN_S = 0.1  # stop: what is left of ``within`` to kill the child and reap it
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

    @property
    def pid(self) -> int | None:
        """The child's process id while it runs."""
        return None if self._child is None else self._child.pid

    def start(self) -> None:
        self._sock = _bind(self._host, self._port)
        ours, theirs = socket.socketpair()
        console = api_settings.console_dir()  # read now: a test may point it elsewhere
        settings = {
            **self._settings,
            "log_level": log.getEffectiveLevel(),
            "live_poll_s": api_settings.LIVE_POLL_S,
            "live_heartbeat_s": api_settings.LIVE_HEARTBEAT_S,
            "console": None if console is None else str(console),
        }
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
                child.wait(max(0.0, within - KILL_MARGIN_S))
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
