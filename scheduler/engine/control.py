"""The engine's local control API: a small JSON-over-HTTP server, and its client.

Endpoints (documented in ``docs/api.md``)::

    GET  /status    cameras (owner, tour and step, next step, relays, last frame) and buses
    GET  /metrics   Prometheus text exposition (docs/metrics.md), if the target has metrics
    POST /control   {"camera": "gate", "command": "move left", "for": "5s"}
    POST /hold      {"camera": "gate", "for": "10m"}        ("for" optional: until release)
    POST /release   {"camera": "gate"}
    POST /reload    {}                                        re-read tours from the database
    POST /pause     {"cameras": ["gate"], "for": "30m"}       (both optional: all, until resumed)
    POST /resume    {"cameras": ["gate"]}                     (optional: every paused camera)
    POST /events/NAME {"state": "on"}                         ("on" or "off"; optional: on)

The server binds 127.0.0.1 by default. Binding any other address needs a token
(the server refuses to start without one) and then every request must carry
``Authorization: Bearer <token>``; a token given on loopback is enforced too.
Every error, the HTTP layer's own included, comes back as ``{"error": "..."}``.
Every answer is JSON but that of ``/metrics``, which is Prometheus's text format.

The server defends itself before it trusts a request: the token is checked as soon
as the headers are in, before the route and before any byte of a body; a body is
read only with a valid ``Content-Length`` of at most :data:`MAX_BODY`; a request's
head and body must arrive within ``request_timeout`` (one deadline for the whole
request, not per read, so a client trickling bytes is cut off too); and at most
``max_connections`` connections are served at once, the next ones answered 503 at
once by the accepting thread. Every read goes through :class:`_RequestReader`,
which applies the deadline and a byte budget (the head may not exceed
:data:`MAX_HEAD`).

The server knows nothing of cameras: it parses, authenticates and hands each
request to a :class:`ControlTarget` (the runtime), so it is tested with a fake.
"""

from __future__ import annotations

import hmac
import io
import json
import logging
import math
import re
import socket
import sys
import threading
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Mapping
from datetime import timedelta
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from scheduler.clock import Clock, SystemClock
from scheduler.engine.controlargs import DEFAULT_HOST, DEFAULT_PORT, parse_seconds, require_token
from scheduler.errors import BbvError, ControlError, NotFoundError
from scheduler.protocol import Command, parse_command
from scheduler.tour.duration import format_duration

if TYPE_CHECKING:
    from _typeshed import WriteableBuffer

log = logging.getLogger(__name__)

MAX_BODY = 64 * 1024
MAX_HEAD = 32 * 1024  # request line and headers; a bearer token and a few headers need ~1 KiB
MAX_REQUEST_LINE = 8 * 1024
MAX_ACTOR = 64
REQUEST_TIMEOUT_S = 5.0
# Above the 200 concurrent status clients the API is measured with (bench/api.py);
# each connection is a thread, so this also bounds the server's threads.
MAX_CONNECTIONS = 256
# Linux caps it at net.core.somaxconn (4096 on current kernels). The socketserver
# default of 5 left 5-61 of 200 concurrent status requests unanswered after 10 s
# (their connection attempts dropped and retried).
LISTEN_BACKLOG = 512
STATUS_MAX_AGE_S = 0.2  # how long one status build serves (see _StatusShare)


class CameraBusyError(ControlError):
    """The camera is driven by an owner that outranks manual control (safety)."""


class EngineStoppingError(ControlError):
    """The engine is shutting down and takes no more commands."""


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

    def event(self, name: str, active: bool, actor: str) -> dict[str, Any]: ...


@runtime_checkable
class MetricsTarget(Protocol):
    """A target that also serves ``GET /metrics`` (others answer it 404)."""

    def metrics(self) -> tuple[bytes, str]:
        """The metrics in a text exposition format, and its content type."""
        ...


def _command_of(value: object) -> Command:
    if isinstance(value, str):
        words = value.split()
    elif isinstance(value, list) and all(isinstance(w, str) for w in value):
        words = list(value)
    else:
        raise ControlError('command must be text such as "move left" or a list of words')
    return parse_command(words)


def _cameras_of(body: dict[str, Any]) -> list[str] | None:
    """``cameras`` of a pause or resume: a list of names or addresses; absent: all."""
    cameras = body.get("cameras")
    if cameras is None:
        return None
    if (
        not isinstance(cameras, list)
        or not cameras
        or not all(isinstance(c, str | int) and not isinstance(c, bool) for c in cameras)
    ):
        raise ControlError("cameras must be a list of camera names or addresses (or left out: all)")
    return [str(c) for c in cameras]


def _camera_of(body: dict[str, Any]) -> str:
    camera = body.get("camera")
    if isinstance(camera, int) and not isinstance(camera, bool):
        return str(camera)
    if not isinstance(camera, str) or not camera.strip():
        raise ControlError("camera is required: a camera name or an address 1-96")
    return camera.strip()


def _optional_seconds(body: dict[str, Any]) -> float | None:
    value = body.get("for")
    return None if value is None else parse_seconds(value)


def _for_text(seconds: float) -> str:
    """``for`` as the API reads it: the one grammar has no bare numbers (``2.5`` -> ``2.5s``)."""
    return format_duration(timedelta(seconds=seconds))


def _status_of(err: BbvError) -> int:
    if isinstance(err, NotFoundError):
        return 404
    if isinstance(err, CameraBusyError):
        return 409
    if isinstance(err, EngineStoppingError | NotDeliveredError):
        return 503
    return 400


Route = Callable[[ControlTarget, dict[str, Any], str], dict[str, Any]]

EVENTS = "/events/"


def _event(target: ControlTarget, body: dict[str, Any], actor: str) -> dict[str, Any]:
    # _serve puts the NAME of /events/NAME in the body as "event".
    state = body.get("state", "on")
    if state not in ("on", "off"):
        raise ControlError(f'state must be "on" or "off" (or left out: on), got {state!r}')
    return target.event(str(body["event"]), state == "on", actor)


def _event_name(path: str) -> str:
    name = urllib.parse.unquote(path[len(EVENTS) :])
    if not name or "/" in name or not name.isprintable() or len(name) > MAX_ACTOR:
        raise ControlError(f"an event name is one path segment of printable text, got {name!r}")
    return name


def _control(target: ControlTarget, body: dict[str, Any], actor: str) -> dict[str, Any]:
    command = _command_of(body.get("command"))
    return target.manual(_camera_of(body), command, _optional_seconds(body), actor)


# path -> (its one method, what it does)
_ROUTES: dict[str, tuple[str, Route]] = {
    "/status": ("GET", lambda t, b, a: t.status()),  # served through _StatusShare
    "/metrics": ("GET", lambda t, b, a: {}),  # served by _Handler._metrics: not JSON
    "/control": ("POST", _control),
    "/hold": ("POST", lambda t, b, a: t.hold(_camera_of(b), _optional_seconds(b), a)),
    "/release": ("POST", lambda t, b, a: t.release(_camera_of(b), a)),
    "/reload": ("POST", lambda t, b, a: t.reload()),
    "/pause": ("POST", lambda t, b, a: t.pause(_cameras_of(b), _optional_seconds(b), a)),
    "/resume": ("POST", lambda t, b, a: t.unpause(_cameras_of(b), a)),
    EVENTS: ("POST", _event),  # /events/NAME
}
# A request without a Content-Length has no body (RFC 9112 6.3): {} for these.
_BODY_OPTIONAL = frozenset({"/reload", "/pause", "/resume", EVENTS})


def _route_key(path: str) -> str:
    return EVENTS if path.startswith(EVENTS) else path


def _actor_of(body: dict[str, Any], peer: str) -> str:
    given = body.get("actor")
    if given is None or (isinstance(given, str) and not given.strip()):
        return f"api client {peer}"
    # It goes to the audit log and to the terminal of whoever reads it: a newline would
    # forge a line, an escape sequence would drive that terminal.
    if not isinstance(given, str) or len(given.strip()) > MAX_ACTOR or not given.isprintable():
        raise ControlError(
            f"actor must be printable text of at most {MAX_ACTOR} characters, no control "
            'characters, such as "ops@desk"'
        )
    return f"{given.strip()} via {peer}"


def _own_actor(text: str) -> str:
    """What a client sends as its actor: its name, cut to what the server accepts."""
    return "".join(ch for ch in text if ch.isprintable()).strip()[:MAX_ACTOR]


class _HeadTooLarge(Exception):
    """The request line and headers went past :data:`MAX_HEAD`."""


class _Refused(Exception):
    """A request the HTTP layer turns away (bad length, no token, wrong method...)."""

    def __init__(self, code: int, message: str, headers: Mapping[str, str] | None = None):
        super().__init__(message)
        self.code, self.message, self.headers = code, message, dict(headers or {})


def _encode(body: dict[str, Any]) -> bytes:
    return (json.dumps(body, sort_keys=True, default=str) + "\n").encode()


def _close_gently(sock: socket.socket) -> None:
    """Close after the answer, reading first what the client sent and no one read.

    Closing a socket with unread bytes sends a reset instead of a FIN, and a reset can
    cost the client the answer still in flight (RFC 9112 9.6). Only what has already
    arrived is read: the accepting thread closes refused connections with this, and
    must never wait on a client.
    """
    try:
        sock.shutdown(socket.SHUT_WR)
        sock.setblocking(False)
        left = MAX_HEAD + MAX_BODY
        while left > 0 and (chunk := sock.recv(min(left, 16 * 1024))):
            left -= len(chunk)
    except OSError:
        pass  # BlockingIOError: nothing more has arrived; else the peer is gone
    finally:
        sock.close()


class _RequestReader(io.RawIOBase):
    """The connection's socket as the handler reads it, one request at a time.

    Each read waits at most until the request's deadline (set by :meth:`start`), so
    the whole request, not each read, is bounded in time; and each read takes at most
    what is left of the request's byte budget.
    """

    def __init__(self, sock: socket.socket, clock: Clock) -> None:
        self._sock, self._clock = sock, clock
        self.deadline = math.inf
        self.budget = 0
        self.received = 0  # bytes of this request read from the socket so far

    def start(self, timeout: float, budget: int) -> None:
        self.deadline = self._clock.monotonic() + timeout
        self.budget, self.received = budget, 0

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: WriteableBuffer) -> int:
        if self.budget <= 0:
            raise _HeadTooLarge
        left = self.deadline - self._clock.monotonic()
        if left <= 0:
            raise TimeoutError("the request did not arrive in time")
        self._sock.settimeout(left)
        with memoryview(buffer) as view:
            count = self._sock.recv_into(view[: self.budget])
        self.budget -= count
        self.received += count
        return count


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.1"
    # What a request that names no version (or a bad one) is answered as. The default,
    # HTTP/0.9, answers with a bare body: no status line, no JSON content type.
    default_request_version = "HTTP/1.0"

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("control API: " + format, *args)

    def setup(self) -> None:
        super().setup()
        self.rfile.close()
        self._reader = _RequestReader(self.connection, self.server.clock)
        self.rfile = io.BufferedReader(self._reader)
        self._responded = False
        self._unread_body = False

    def handle_one_request(self) -> None:
        """One request, start to end, within the server's request timeout."""
        self._reader.start(self.server.request_timeout, MAX_HEAD)
        self._responded = self._unread_body = False
        self.requestline, self.request_version, self.command = "", "", ""
        try:
            self.raw_requestline = self.rfile.readline(MAX_REQUEST_LINE + 1)
            if len(self.raw_requestline) > MAX_REQUEST_LINE:
                self.send_error(414, f"request line above {MAX_REQUEST_LINE} bytes")
                return
            if not self.raw_requestline:
                self.close_connection = True
                return
            if not self.parse_request():  # it has answered (400, 431, 505)
                return
            self._reader.budget = MAX_BODY + MAX_HEAD
            self._serve()
        except _HeadTooLarge:
            self.send_error(431, f"request line and headers above {MAX_HEAD} bytes")
        except TimeoutError:
            self.close_connection = True
            if self._reader.received and not self._responded:
                # Best effort: the client may be gone or not reading.
                try:
                    timeout = self.server.request_timeout
                    self.send_error(408, f"the request did not arrive within {timeout:g} s")
                except OSError:
                    pass
        except ConnectionError as err:
            self._gone(err)

    def _gone(self, err: BaseException) -> None:
        self.close_connection = True
        log.debug("control API: %s went away (%s)", self.client_address[0], type(err).__name__)

    def handle_expect_100(self) -> bool:
        # Not yet: "100 Continue" goes out only once the token, the route and the length
        # are known good (in _body), so a refused client is not invited to send its body.
        return True

    def send_error(self, code: int, message: str | None = None, explain: str | None = None) -> None:
        """Every error the HTTP layer answers itself (414, 431, 400, 505...) as JSON."""
        text = message or HTTPStatus(code).phrase
        if explain:
            text = f"{text} ({explain})"
        self.log_error("code %d, message %s", code, text)
        self.close_connection = True
        self._reply(code, {"error": text})

    def _reply(
        self,
        code: int,
        body: dict[str, Any] | bytes,
        headers: Mapping[str, str] | None = None,
        content_type: str = "application/json",
    ) -> None:
        data = body if isinstance(body, bytes) else _encode(body)
        # The reads may have left the socket's timeout at the few ms the request had left.
        self.connection.settimeout(self.server.request_timeout)
        self._responded = True
        self.send_response(code)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(data)))
        for name, value in (headers or {}).items():
            self.send_header(name, value)
        if code == 401:
            self.send_header("WWW-Authenticate", 'Bearer realm="bbv"')
        if self._unread_body or self.close_connection:
            # An unread body would be taken for the next request.
            self.send_header("Connection", "close")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(data)

    def _authorised(self) -> bool:
        token = self.server.token
        if token is None:
            return True
        given = self.headers.get("Authorization", "")
        scheme, _, value = given.partition(" ")
        return scheme.lower() == "bearer" and hmac.compare_digest(value.strip(), token)

    def _declares_body(self) -> bool:
        length = (self.headers.get("Content-Length") or "0").strip()
        return length != "0" or "Transfer-Encoding" in self.headers

    def _length(self, required: bool) -> int:
        """The body's length from its headers, refused before a byte of it is read."""
        if "Transfer-Encoding" in self.headers:
            raise _Refused(411, "send the body with a Content-Length (no Transfer-Encoding)")
        values = {v.strip() for v in self.headers.get_all("Content-Length", [])}
        if not values:
            if required:
                raise _Refused(411, "a Content-Length is required (the body is a JSON object)")
            return 0
        if len(values) > 1:
            raise _Refused(400, "conflicting Content-Length headers")
        (text,) = values
        # int() would take "+5", " 5" and "1_0"; a length is digits only.
        if not re.fullmatch(r"[0-9]{1,19}", text):
            raise _Refused(400, f"Content-Length must be a number of bytes, got {text[:24]!r}")
        length = int(text)
        if length > MAX_BODY:
            raise _Refused(413, f"request body of {length} bytes, above {MAX_BODY}")
        return length

    def _body(self, required: bool) -> dict[str, Any]:
        self._unread_body = self._declares_body()
        length = self._length(required)
        if length and self.headers.get("Expect", "").lower() == "100-continue":
            self.send_response_only(100)
            self.end_headers()
        raw = self.rfile.read(length) if length else b""
        self._unread_body = False
        if len(raw) < length:
            self.close_connection = True
            raise _Refused(400, f"the body ended after {len(raw)} of {length} bytes")
        if not raw.strip():
            return {}
        try:
            body = json.loads(raw)
        except (UnicodeDecodeError, ValueError) as err:
            raise _Refused(400, f"request body is not JSON: {err}") from err
        if not isinstance(body, dict):
            raise _Refused(400, "request body must be a JSON object")
        return body

    def _route(self, path: str) -> Route:
        if not self._authorised():
            raise _Refused(401, "missing or wrong API token (Authorization: Bearer ...)")
        known = _ROUTES.get(_route_key(path))
        if known is None:
            raise _Refused(404, f"no {self.command} {path}; see docs/api.md")
        method, route = known
        if self.command != method:
            raise _Refused(405, f"no {self.command} {path}; see docs/api.md", {"Allow": method})
        return route

    def _serve(self) -> None:
        path = self.path.split("?", 1)[0].rstrip("/") or "/"
        try:
            route = self._route(path)
            if self.command == "POST":
                body = self._body(required=_route_key(path) not in _BODY_OPTIONAL)
            else:
                self._unread_body = self._declares_body()
                body = {}
            actor = _actor_of(body, self.client_address[0])
            if _route_key(path) == EVENTS:
                body = {**body, "event": _event_name(path)}
        except _Refused as err:
            # Whatever else the client sent is not to be trusted as the next request.
            self.close_connection = True
            self._reply(err.code, {"error": err.message}, err.headers)
            return
        except BbvError as err:
            self._reply(_status_of(err), {"error": str(err)})
            return
        answer: dict[str, Any] | bytes
        try:
            if path == "/status":
                answer = self.server.status.get()
            elif path == "/metrics":
                self._metrics()
                return
            else:
                try:
                    answer = route(self.server.target, body, actor)
                finally:  # a refused command may still have changed something
                    self.server.status.invalidate()
        except BbvError as err:
            self._reply(_status_of(err), {"error": str(err)})
            return
        except Exception as err:
            log.exception("control API: %s %s failed", self.command, path)
            self._reply(500, {"error": f"internal error: {type(err).__name__}: {err}"})
            return
        self._reply(200, answer)

    def _metrics(self) -> None:
        target = self.server.target
        if not isinstance(target, MetricsTarget):
            self._reply(404, {"error": "this engine serves no metrics"})
            return
        body, content_type = target.metrics()
        self._reply(200, body, content_type=content_type)


class _StatusShare:
    """``GET /status`` answers, one build shared by every request while it is fresh.

    A build holds the engine's lock (4.3 ms for 96 cameras); 200 clients asking back
    to back held it most of the time and left tour frames 1.5 s late at p99
    (bench/api.py). So requests arriving while a build runs wait for it and share it,
    and a snapshot serves for ``max_age`` seconds from when its build began. Any
    command through the API makes the next answer a fresh build, so a client sees
    the effect of its own command.
    """

    def __init__(self, target: ControlTarget, clock: Clock, max_age: float) -> None:
        self._target, self._clock, self._max_age = target, clock, max_age
        self._lock = threading.Lock()
        self._data: bytes | None = None
        self._began = -math.inf
        self._built_for = self._generation = 0

    def get(self) -> bytes:
        with self._lock:
            fresh = self._clock.monotonic() - self._began <= self._max_age
            if self._data is None or not fresh or self._built_for != self._generation:
                generation, began = self._generation, self._clock.monotonic()
                self._data = _encode(self._target.status())
                self._began, self._built_for = began, generation
            return self._data

    def invalidate(self) -> None:
        # Not under the lock: a command must not wait for a build. A build that began
        # before this carries the old generation and is not shared after it.
        self._generation += 1


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = LISTEN_BACKLOG

    def __init__(
        self,
        address: tuple[str, int],
        target: ControlTarget,
        token: str | None,
        *,
        max_connections: int,
        request_timeout: float,
        clock: Clock,
    ) -> None:
        self.target, self.token, self.clock = target, token, clock
        self.max_connections, self.request_timeout = max_connections, request_timeout
        self.refused = 0
        self.status = _StatusShare(target, clock, STATUS_MAX_AGE_S)
        self._slots = threading.BoundedSemaphore(max_connections)
        self._warned_at = -math.inf
        super().__init__(address, _Handler)

    def process_request(
        self, request: socket.socket | tuple[bytes, socket.socket], client_address: Any
    ) -> None:
        if not self._slots.acquire(blocking=False):
            self._refuse(request, client_address)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self._slots.release()
            raise

    def process_request_thread(
        self, request: socket.socket | tuple[bytes, socket.socket], client_address: Any
    ) -> None:
        try:
            self.finish_request(request, client_address)
        except Exception:
            self.handle_error(request, client_address)
        finally:
            # The slot is free before the socket closes: a client that sees the close
            # and connects again finds it free.
            self._slots.release()
            self.shutdown_request(request)

    def _refuse(self, request: socket.socket | tuple[bytes, socket.socket], peer: Any) -> None:
        """Answer 503 from the accepting thread, never waiting on the client."""
        self.refused += 1
        now = self.clock.monotonic()
        if now - self._warned_at >= 60:
            self._warned_at = now
            log.warning(
                "control API: %d connections open, the most it serves; refusing %s "
                "(and others for a minute without saying)",
                self.max_connections,
                peer[0] if isinstance(peer, tuple) else peer,
            )
        if not isinstance(request, socket.socket):
            return
        body = _encode(
            {"error": f"the control API serves {self.max_connections} connections at once; retry"}
        )
        head = (
            "HTTP/1.1 503 Service Unavailable\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\nRetry-After: 1\r\nConnection: close\r\n\r\n"
        )
        try:
            request.setblocking(False)
            request.send(head.encode() + body)  # a fresh socket's buffer takes it whole
        except OSError:
            pass
        _close_gently(request)

    def shutdown_request(self, request: socket.socket | tuple[bytes, socket.socket]) -> None:
        if isinstance(request, socket.socket):
            _close_gently(request)
        else:
            super().shutdown_request(request)

    def handle_error(
        self, request: socket.socket | tuple[bytes, socket.socket], client_address: Any
    ) -> None:
        err = sys.exc_info()[1]
        peer = client_address[0] if isinstance(client_address, tuple) else client_address
        if isinstance(err, ConnectionError | TimeoutError):
            log.debug("control API: %s went away (%s)", peer, type(err).__name__)
        else:
            log.error("control API: the connection from %s failed", peer, exc_info=True)


class ControlServer:
    """The API server on its own thread; ``start`` binds, ``stop`` shuts it down."""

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
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None

    @property
    def address(self) -> tuple[str, int]:
        if self._server is None:
            return (self._host, self._port)
        host, port = self._server.server_address[:2]
        return (str(host), int(port))

    @property
    def url(self) -> str:
        host, port = self.address
        return f"http://{host}:{port}"

    def start(self) -> None:
        try:
            self._server = _Server(
                (self._host, self._port),
                self._target,
                self._token,
                max_connections=self._max_connections,
                request_timeout=self._request_timeout,
                clock=self._clock,
            )
        except OSError as err:
            raise ControlError(
                f"cannot serve the control API on {self._host}:{self._port}: {err.strerror or err}"
            ) from err
        self._thread = threading.Thread(
            target=self._server.serve_forever,
            kwargs={"poll_interval": 0.05},
            name="control-api",
            daemon=True,
        )
        self._thread.start()

    def stop(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None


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
        path = EVENTS + urllib.parse.quote(name, safe="")
        return self.request("POST", path, {"state": "on" if active else "off"})
