"""The engine's local control API: a small JSON-over-HTTP server, and its client.

Endpoints (documented in ``docs/api.md``)::

    GET  /status    cameras (owner, tour and step, next step, relays, last frame) and buses
    POST /control   {"camera": "gate", "command": "move left", "for": "5s"}
    POST /hold      {"camera": "gate", "for": "10m"}        ("for" optional: until release)
    POST /release   {"camera": "gate"}
    POST /reload    {}                                        re-read tours from the database

The server binds 127.0.0.1 by default. Binding any other address needs a token
(the server refuses to start without one) and then every request must carry
``Authorization: Bearer <token>``; a token given on loopback is enforced too.
Errors come back as ``{"error": "..."}`` with 400 (bad request), 401 (no or wrong
token), 404 (no such endpoint or camera), 409 (the camera is under a higher owner)
or 503 (the engine is stopping).

The server knows nothing of cameras: it parses, authenticates and hands each
request to a :class:`ControlTarget` (the runtime), so it is tested with a fake.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import logging
import re
import threading
import urllib.error
import urllib.request
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Protocol

from scheduler.errors import BbvError, ControlError, NotFoundError
from scheduler.protocol import Command, parse_command

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 7457
MAX_BODY = 64 * 1024
TOKEN_ENV = "BBV_API_TOKEN"
API_ENV = "BBV_API"


class CameraBusyError(ControlError):
    """The camera is driven by an owner that outranks manual control (safety)."""


class EngineStoppingError(ControlError):
    """The engine is shutting down and takes no more commands."""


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


_DURATION = re.compile(r"(?:(\d+(?:\.\d+)?)h)?(?:(\d+(?:\.\d+)?)m(?!s))?(?:(\d+(?:\.\d+)?)s)?")
_MS = re.compile(r"(\d+(?:\.\d+)?)ms")


def parse_seconds(value: object, field: str = "for") -> float:
    """A positive duration: a number of seconds, or text like ``10s``, ``1m30s``, ``500ms``."""
    seconds: float | None = None
    if isinstance(value, int | float) and not isinstance(value, bool):
        seconds = float(value)
    elif isinstance(value, str):
        text = value.strip().lower().replace(" ", "")
        if (ms := _MS.fullmatch(text)) is not None:
            seconds = float(ms.group(1)) / 1000
        elif (match := _DURATION.fullmatch(text)) is not None and any(match.groups()):
            h, m, s = (float(g or 0) for g in match.groups())
            seconds = h * 3600 + m * 60 + s
        else:
            try:
                seconds = float(text)
            except ValueError:
                seconds = None
    if seconds is None or not 0 < seconds <= 7 * 86400:
        raise ControlError(
            f"{field} must be a duration above 0 and at most 7 days, such as 10s, 1m30s or "
            f"500ms; got {value!r}"
        )
    return seconds


def _command_of(value: object) -> Command:
    if isinstance(value, str):
        words = value.split()
    elif isinstance(value, list) and all(isinstance(w, str) for w in value):
        words = list(value)
    else:
        raise ControlError('command must be text such as "move left" or a list of words')
    return parse_command(words)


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


def _status_of(err: BbvError) -> int:
    if isinstance(err, NotFoundError):
        return 404
    if isinstance(err, CameraBusyError):
        return 409
    if isinstance(err, EngineStoppingError):
        return 503
    return 400


Route = Callable[[ControlTarget, dict[str, Any], str], dict[str, Any]]


def _control(target: ControlTarget, body: dict[str, Any], actor: str) -> dict[str, Any]:
    command = _command_of(body.get("command"))
    return target.manual(_camera_of(body), command, _optional_seconds(body), actor)


_POST_ROUTES: dict[str, Route] = {
    "/control": _control,
    "/hold": lambda t, b, a: t.hold(_camera_of(b), _optional_seconds(b), a),
    "/release": lambda t, b, a: t.release(_camera_of(b), a),
    "/reload": lambda t, b, a: t.reload(),
}


def _actor_of(body: dict[str, Any], peer: str) -> str:
    given = body.get("actor")
    if isinstance(given, str) and given.strip():
        return f"{given.strip()[:80]} via {peer}"
    return f"api client {peer}"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def parse_hostport(text: str, default_host: str = DEFAULT_HOST) -> tuple[str, int]:
    """``HOST:PORT``, ``:PORT`` or ``PORT`` (port 0 picks a free one)."""
    host, _, port = text.rpartition(":")
    host = host.strip("[]") or default_host
    try:
        number = int(port)
    except ValueError:
        raise ControlError(f"API address must be HOST:PORT, got {text!r}") from None
    if not 0 <= number <= 65535:
        raise ControlError(f"API port must be 0-65535, got {number}")
    return host, number


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("control API: " + format, *args)

    def _reply(self, code: int, body: dict[str, Any]) -> None:
        data = (json.dumps(body, sort_keys=True, default=str) + "\n").encode()
        self.send_response(code)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        if code == 401:
            self.send_header("WWW-Authenticate", 'Bearer realm="bbv"')
        self.end_headers()
        self.wfile.write(data)

    def _authorised(self) -> bool:
        token = self.server.token
        if token is None:
            return True
        given = self.headers.get("Authorization", "")
        scheme, _, value = given.partition(" ")
        return scheme.lower() == "bearer" and hmac.compare_digest(value.strip(), token)

    def _read_body(self) -> dict[str, Any]:
        try:
            length = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            raise ControlError("Content-Length is not a number") from None
        if length > MAX_BODY:
            raise ControlError(f"request body above {MAX_BODY} bytes")
        raw = self.rfile.read(length) if length else b""
        if not raw.strip():
            return {}
        try:
            body = json.loads(raw)
        except (UnicodeDecodeError, ValueError) as err:
            raise ControlError(f"request body is not JSON: {err}") from err
        if not isinstance(body, dict):
            raise ControlError("request body must be a JSON object")
        return body

    def _serve(self, method: str) -> None:
        path = self.path.split("?", 1)[0].rstrip("/") or "/"
        if not self._authorised():
            self._reply(401, {"error": "missing or wrong API token (Authorization: Bearer ...)"})
            return
        target = self.server.target
        try:
            if method == "GET" and path == "/status":
                self._reply(200, target.status())
                return
            route = _POST_ROUTES.get(path) if method == "POST" else None
            if route is None:
                known = path == "/status" or path in _POST_ROUTES
                code = 405 if known else 404
                self._reply(code, {"error": f"no {method} {path}; see docs/api.md"})
                return
            body = self._read_body()
            self._reply(200, route(target, body, _actor_of(body, self.client_address[0])))
        except BbvError as err:
            self._reply(_status_of(err), {"error": str(err)})
        except Exception as err:
            log.exception("control API: %s %s failed", method, path)
            self._reply(500, {"error": f"internal error: {type(err).__name__}: {err}"})

    def do_GET(self) -> None:
        self._serve("GET")

    def do_POST(self) -> None:
        self._serve("POST")


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address: tuple[str, int], target: ControlTarget, token: str | None):
        self.target = target
        self.token = token
        super().__init__(address, _Handler)


def require_token(host: str, token: str | None) -> None:
    """Refuse an API bound beyond loopback without a token."""
    if not is_loopback(host) and not token:
        raise ControlError(
            f"the control API on {host} would be reachable from the network: give a token "
            f"(--api-token or {TOKEN_ENV}) or bind 127.0.0.1"
        )


class ControlServer:
    """The API server on its own thread; ``start`` binds, ``stop`` shuts it down."""

    def __init__(
        self,
        target: ControlTarget,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        *,
        token: str | None = None,
    ) -> None:
        require_token(host, token)
        self._target, self._host, self._port, self._token = target, host, port, token or None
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
            self._server = _Server((self._host, self._port), self._target, self._token)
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
        self.actor = actor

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
            body["for"] = seconds
        return self.request("POST", "/control", body)

    def hold(self, camera: str, seconds: float | None = None) -> dict[str, Any]:
        body: dict[str, Any] = {"camera": camera}
        if seconds is not None:
            body["for"] = seconds
        return self.request("POST", "/hold", body)

    def release(self, camera: str) -> dict[str, Any]:
        return self.request("POST", "/release", {"camera": camera})

    def reload(self) -> dict[str, Any]:
        return self.request("POST", "/reload", {})
