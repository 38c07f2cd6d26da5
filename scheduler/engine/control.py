"""The engine's control API: its contract, its server's front, and its client.

Endpoints (documented in ``docs/api.md``; the server publishes its OpenAPI document
at ``/openapi.json`` and a docs page at ``/docs``)::

    GET  /status    cameras (owner, tour and step, next step, relays, last frame) and buses
    GET  /metrics   Prometheus text exposition (docs/metrics.md), if the target has metrics
    GET  /live      Server-Sent Events: the status whenever it changes
    POST /control   {"camera": "gate", "command": "move left", "for": "5s"}
    POST /hold      {"camera": "gate", "for": "10m"}        ("for" optional: until release)
    POST /release   {"camera": "gate"}
    POST /reload    {}                                        re-read tours from the database
    POST /pause     {"cameras": ["gate"], "for": "30m"}       (both optional: all, until resumed)
    POST /resume    {"cameras": ["gate"]}                     (optional: every paused camera)
    POST /events/N  {"state": "on"}                           ("off"; optional: "on")
    POST /tours/N/enable, POST /tours/N/disable  {}           switch a tour, job or alarm
    POST /login     {"token": "..."}                          sets the bbv_token cookie
    POST /logout    {}                                        clears it
    GET  /timeline.svg?day=YYYY-MM-DD, GET /log?limit=N&camera=C&kind=audit|relay|run
                    if the target has them (TimelineTarget, LogTarget); else 404

The server binds 127.0.0.1 by default. Binding any other address needs a token
(the server refuses to start without one) and then every request must carry
``Authorization: Bearer <token>`` or the ``bbv_token`` cookie; a token given on
loopback is enforced too. Every error comes back as ``{"error": "..."}``.

The server itself (FastAPI on uvicorn, :mod:`scheduler.api`) runs in a child process
that :meth:`ControlServer.start` starts (:mod:`scheduler.api.server`); this process
never imports the web framework: ``bbv status`` and ``bbv control`` need only
:class:`ControlClient`, on ``urllib``, and start as fast as before.

The server knows nothing of cameras: it parses, authenticates and hands each
request to a :class:`ControlTarget` (the runtime), so it is tested with a fake.
"""

from __future__ import annotations

import json
import threading
import urllib.error
import urllib.parse
import urllib.request
from datetime import date, timedelta
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from scheduler.clock import Clock, SystemClock
from scheduler.engine.controlargs import DEFAULT_HOST, DEFAULT_PORT, require_token
from scheduler.errors import BbvError, ControlError, NotFoundError
from scheduler.tour.duration import format_duration

if TYPE_CHECKING:
    from scheduler.api.server import ApiServer
    from scheduler.protocol import Command

MAX_BODY = 64 * 1024
MAX_HEAD = 32 * 1024  # request line and headers; a bearer token and a few headers need ~1 KiB
MAX_REQUEST_LINE = 8 * 1024
MAX_HEADERS = 100
MAX_ACTOR = 64
REQUEST_TIMEOUT_S = 5.0
# Above the 200 concurrent status clients the API is measured with (bench/api.py).
# A connection costs no thread (the server is one event loop), but each holds memory
# and a file descriptor.
MAX_CONNECTIONS = 256
# Linux caps it at net.core.somaxconn (4096 on current kernels). The socketserver
# default of 5 left 5-61 of 200 concurrent status requests unanswered after 10 s
# (their connection attempts dropped and retried).
LISTEN_BACKLOG = 512
STATUS_MAX_AGE_S = 0.2  # how long one status build serves (scheduler.api.share)
STOP_WITHIN_S = 1.0  # ControlServer.stop waits this long for the server's process


class CameraBusyError(ControlError):
    """The camera is driven by an owner that outranks manual control (safety)."""


class EngineStoppingError(ControlError):
    """The engine is shutting down and takes no more commands."""


class ReadOnlySourceError(ControlError):
    """The engine's definitions come from files it cannot change (``--tours``, ``--demo``)."""


class NotDeliveredError(ControlError):
    """A manual command did not reach the wire in time and was dropped (never sent late)."""


class ControlTarget(Protocol):
    """What the API asks of the engine; each returns a JSON-able dict.

    ``actor`` is who asked (``user@host`` as the client says, else the peer address),
    for the audit log.
    """

    def status(self) -> dict[str, Any]: ...

    def manual(
        self, camera: str, command: Command, duration_s: float | None, actor: str
    ) -> dict[str, Any]: ...

    def hold(self, camera: str, duration_s: float | None, actor: str) -> dict[str, Any]: ...

    def release(self, camera: str, actor: str) -> dict[str, Any]: ...

    def reload(self) -> dict[str, Any]: ...

    def pause(
        self, cameras: list[str] | None, duration_s: float | None, actor: str
    ) -> dict[str, Any]: ...

    def unpause(self, cameras: list[str] | None, actor: str) -> dict[str, Any]: ...

    def event(self, name: str, active: bool, actor: str) -> dict[str, Any]:
        """An event (what alarms listen for) going on or off; NotFoundError if no alarm
        listens for it."""
        ...

    def set_enabled(self, name: str, enabled: bool, actor: str) -> dict[str, Any]:
        """Enable or disable a tour, job or alarm where the definitions are kept, then
        reload; ReadOnlySourceError if they come from files."""
        ...


@runtime_checkable
class MetricsTarget(Protocol):
    """A target that also serves ``GET /metrics`` (others answer it 404)."""

    def metrics(self) -> tuple[bytes, str]:
        """The metrics in a text exposition format, and its content type."""
        ...


@runtime_checkable
class TimelineTarget(Protocol):
    """A target that also serves ``GET /timeline.svg`` (others answer it 404)."""

    def timeline_svg(self, day: date | None) -> str:
        """The day's timeline (None: today) as an SVG document."""
        ...


@runtime_checkable
class LogTarget(Protocol):
    """A target that also serves ``GET /log`` (others answer it 404)."""

    def log_entries(self, limit: int, camera: str | None, kind: str | None) -> list[dict[str, Any]]:
        """The newest ``limit`` entries, of one camera and one kind (audit, relay, run) if given."""
        ...


@runtime_checkable
class LiveLogTarget(Protocol):
    """A target whose log entries ``GET /live`` streams as they are recorded (others
    stream the status only)."""

    def log_since(self, seq: int | None) -> tuple[list[dict[str, Any]], int]:
        """The entries recorded after number ``seq``, oldest first, each with its
        ``seq`` (None: none), and the newest number."""
        ...


def status_of(err: BbvError) -> int:
    """The HTTP status of an error the engine raised on purpose."""
    if isinstance(err, NotFoundError):
        return 404
    if isinstance(err, CameraBusyError | ReadOnlySourceError):
        return 409
    if isinstance(err, EngineStoppingError | NotDeliveredError):
        return 503
    return 400


def encode(body: dict[str, Any]) -> bytes:
    return (json.dumps(body, sort_keys=True, default=str) + "\n").encode()


def _for_text(seconds: float) -> str:
    """``for`` as the API reads it: the one grammar has no bare numbers (``2.5`` -> ``2.5s``)."""
    return format_duration(timedelta(seconds=seconds))


def _own_actor(text: str) -> str:
    """What a client sends as its actor: its name, cut to what the server accepts."""
    return "".join(ch for ch in text if ch.isprintable()).strip()[:MAX_ACTOR]


class ControlServer:
    """The API server (FastAPI on uvicorn, in a child process); ``start`` binds and
    waits until it serves, ``stop`` shuts it down within :data:`STOP_WITHIN_S`."""

    def __init__(
        self,
        target: ControlTarget,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        *,
        token: str | None = None,
        max_connections: int = MAX_CONNECTIONS,
        request_timeout: float = REQUEST_TIMEOUT_S,
        clock: Clock | None = None,
    ) -> None:
        require_token(host, token)
        if max_connections < 1 or not request_timeout > 0:
            raise ControlError("the control API needs max_connections >= 1 and a timeout above 0")
        self._target, self._host, self._port, self._token = target, host, port, token or None
        self._max_connections, self._request_timeout = max_connections, request_timeout
        self._clock = clock or SystemClock()
        self._server: ApiServer | None = None
        self._lock = threading.Lock()

    @property
    def address(self) -> tuple[str, int]:
        if self._server is None:
            return (self._host, self._port)
        return self._server.address

    @property
    def url(self) -> str:
        host, port = self.address
        return f"http://{host}:{port}"

    @property
    def pid(self) -> int | None:
        """The id of the process that serves HTTP, while it runs."""
        return None if self._server is None else self._server.pid

    def start(self) -> None:
        """Bind and serve; :class:`ControlError` (one line) if the address cannot be had."""
        from scheduler.api.server import ApiServer  # FastAPI and uvicorn: only now

        with self._lock:
            server = ApiServer(
                self._target,
                self._host,
                self._port,
                token=self._token,
                max_connections=self._max_connections,
                request_timeout=self._request_timeout,
                clock=self._clock,
            )
            server.start()
            self._server = server

    def stop(self) -> None:
        with self._lock:
            if self._server is not None:
                self._server.stop(STOP_WITHIN_S)
                self._server = None


class ControlClient:
    """Talks to a running engine's API (what ``bbv control`` and ``bbv status`` use)."""

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        *,
        token: str | None = None,
        timeout: float = 5.0,
        actor: str | None = None,
    ) -> None:
        self.host, self.port, self.token, self.timeout = host, port, token, timeout
        self.actor = None if actor is None else _own_actor(actor)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def request(self, method: str, path: str, body: dict[str, Any] | None = None) -> dict[str, Any]:
        if body is not None and self.actor:
            body = {**body, "actor": self.actor}
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method)
        req.add_header("Content-Type", "application/json")
        if self.token:
            req.add_header("Authorization", f"Bearer {self.token}")
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as resp:
                return self._decode(resp.read())
        except urllib.error.HTTPError as err:
            try:
                message = str(self._decode(err.read()).get("error") or err.reason)
            except ControlError:
                message = str(err.reason)
            raise ControlError(f"engine at {self.url} refused: {message}") from err
        except (urllib.error.URLError, OSError) as err:
            reason = getattr(err, "reason", err)
            raise ControlError(
                f"no engine answers at {self.url} ({reason}); start one with `bbv run`, "
                f"or point --api at it"
            ) from err

    def _decode(self, raw: bytes) -> dict[str, Any]:
        try:
            body = json.loads(raw or b"{}")
        except ValueError as err:
            raise ControlError(f"engine at {self.url} sent something that is not JSON") from err
        if not isinstance(body, dict):
            raise ControlError(f"engine at {self.url} sent JSON that is not an object")
        return body

    def status(self) -> dict[str, Any]:
        return self.request("GET", "/status")

    def control(
        self, camera: str, words: list[str], seconds: float | None = None
    ) -> dict[str, Any]:
        body: dict[str, Any] = {"camera": camera, "command": words}
        if seconds is not None:
            body["for"] = _for_text(seconds)
        return self.request("POST", "/control", body)

    def hold(self, camera: str, seconds: float | None = None) -> dict[str, Any]:
        body: dict[str, Any] = {"camera": camera}
        if seconds is not None:
            body["for"] = _for_text(seconds)
        return self.request("POST", "/hold", body)

    def release(self, camera: str) -> dict[str, Any]:
        return self.request("POST", "/release", {"camera": camera})

    def reload(self) -> dict[str, Any]:
        return self.request("POST", "/reload", {})

    def pause(
        self, cameras: list[str] | None = None, seconds: float | None = None
    ) -> dict[str, Any]:
        body: dict[str, Any] = {} if cameras is None else {"cameras": cameras}
        if seconds is not None:
            body["for"] = _for_text(seconds)
        return self.request("POST", "/pause", body)

    def resume(self, cameras: list[str] | None = None) -> dict[str, Any]:
        return self.request("POST", "/resume", {} if cameras is None else {"cameras": cameras})

    def event(self, name: str, active: bool = True) -> dict[str, Any]:
        path = "/events/" + urllib.parse.quote(name, safe="")
        return self.request("POST", path, {"state": "on" if active else "off"})

    def set_enabled(self, name: str, enabled: bool) -> dict[str, Any]:
        path = "/tours/" + urllib.parse.quote(name, safe="")
        return self.request("POST", f"{path}/{'enable' if enabled else 'disable'}", {})
