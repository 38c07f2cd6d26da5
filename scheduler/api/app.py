"""The control API as a FastAPI application over a :class:`ControlTarget`.

Every endpoint of ``docs/api.md``; every answer JSON (``{"error": ...}`` for every
refusal, FastAPI's and Starlette's own included: 404, 405 with ``Allow``, and what
FastAPI would answer 422 is our 400), but for ``/metrics`` (Prometheus text),
``/timeline.svg``, ``/live`` (Server-Sent Events), the console's files and the docs
page.

The event loop never waits on the engine: every call into the target runs on a
worker thread, except a status snapshot that is still fresh (:class:`StatusShare`),
which the loop serves itself. The token and the declared length are checked by
:class:`_Guard` before routing and before any byte of a body is read, for requests
that did not already pass the connection gate (:mod:`.gate`) that checks them
first.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Awaitable, Callable
from datetime import date
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar
from urllib.parse import quote

from fastapi import FastAPI, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, RedirectResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from scheduler.api import models
from scheduler.api.guard import COOKIE, Refusal, declared_length, refusal, same_token
from scheduler.api.pace import Pace
from scheduler.api.settings import LIVE_HEARTBEAT_S, LIVE_POLL_S, console_dir, docs_assets_dir
from scheduler.api.share import StatusShare
from scheduler.engine.control import (
    ControlTarget,
    LiveLogTarget,
    LogTarget,
    MetricsTarget,
    TimelineTarget,
    encode,
    status_of,
)
from scheduler.engine.feed import missed
from scheduler.errors import BbvError, ControlError

log = logging.getLogger("scheduler.engine.control")

# Routes whose body may be left out (a POST without a Content-Length has no body,
# RFC 9112 6.3): taken as {}.
_BODY_OPTIONAL = frozenset({"/reload", "/pause", "/resume", "/logout"})
_ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": models.ErrorAnswer, "description": what}
    for code, what in [
        (400, "a bad request (the reason names the field)"),
        (401, "no token, or the wrong one"),
        (404, "no such endpoint, camera or event"),
        (405, "a known endpoint, another method (Allow names it)"),
        (409, "the camera is under safety control, or the definitions are read only"),
        (411, "a body without a Content-Length"),
        (413, "a body above 64 KiB"),
        (503, "the engine takes no commands now, or a command was not delivered in time"),
    ]
}

M = TypeVar("M", bound=BaseModel)
# Runs a blocking call on a worker thread (Starlette's pool unless told otherwise).
Offload = Callable[..., Awaitable[Any]]
Endpoint = TypeVar("Endpoint", bound=Callable[..., Any])


class HeadRefused(Exception):
    """A refusal decided from the head (length, token): answered, then the connection
    closes, since whatever else the client sent is not to be read as the next request."""

    def __init__(self, refused: Refusal) -> None:
        super().__init__(refused.message)
        self.refused = refused


def json_response(
    code: int, body: dict[str, Any] | bytes, headers: dict[str, str] | None = None
) -> Response:
    data = body if isinstance(body, bytes) else encode(body)
    return Response(data, status_code=code, media_type="application/json", headers=headers)


def refused_response(refused: Refusal) -> Response:
    headers = {**refused.headers, "Connection": "close"}
    return json_response(refused.code, {"error": refused.message}, headers)


class _Guard:
    """ASGI middleware: the token and the length before routing, ``Connection: close``
    on an answer given before its request's body was read to its end, and ``GET
    /status`` answered here, from the shared snapshot: the one request a control room
    repeats all day skips the framework's routing and handlers (the route below
    documents it and serves the same bytes)."""

    def __init__(
        self, app: ASGIApp, token: str | None, share: StatusShare[Any], offload: Offload
    ) -> None:
        self.app, self.token, self.share, self.offload = app, token, share, offload
        self.pace = Pace()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path: str = scope["path"]
        if len(path) > 1 and path.endswith("/") and not path.startswith("/console"):
            scope = {**scope, "path": path.rstrip("/") or "/"}  # "/status/" is "/status"
        headers = [(k.decode("latin-1").lower(), v.decode("latin-1")) for k, v in scope["headers"]]
        refused = refusal(scope["path"], headers, self.token)
        if refused is not None:
            await refused_response(refused)(scope, receive, send)
            return
        length, _ = declared_length(headers)
        unread = [bool(length) or any(k == "transfer-encoding" for k, _ in headers)]
        if scope["method"] == "GET" and scope["path"] == "/status":
            wait = self.pace.turn(asyncio.get_running_loop().time())
            if wait is None:
                await _status_busy(send)
                return
            if wait > 0:
                await asyncio.sleep(wait)
            await _status_now(self.share, self.offload, send, close=unread[0])
            return

        async def receive_counted() -> Message:
            message = await receive()
            if message["type"] == "http.request" and not message.get("more_body", False):
                unread[0] = False
            return message

        async def send_closing(message: Message) -> None:
            if message["type"] == "http.response.start" and unread[0]:
                # An unread body would be taken for the next request.
                message = {**message, "headers": [*message.get("headers", []), _CLOSE]}
            await send(message)

        await self.app(scope, receive_counted, send_closing)


_CLOSE = (b"connection", b"close")


async def _status_busy(send: Send) -> None:
    """The answer to a status request whose turn is too far off (see :mod:`.pace`)."""
    data = encode(
        {"error": "the control API is answering as many status requests as it may; retry"}
    )
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", b"%d" % len(data)),
        (b"retry-after", b"1"),
    ]
    await send({"type": "http.response.start", "status": 503, "headers": headers})
    await send({"type": "http.response.body", "body": data})


async def _status_now(
    share: StatusShare[Any], offload: Offload, send: Send, *, close: bool
) -> None:
    try:
        data = await share.snapshot(offload)
        code = 200
    except BbvError as err:
        data, code = encode({"error": str(err)}), status_of(err)
    except Exception as err:
        log.error("control API: GET /status failed", exc_info=err)
        data, code = encode({"error": f"internal error: {type(err).__name__}: {err}"}), 500
    headers = [(b"content-type", b"application/json"), (b"content-length", b"%d" % len(data))]
    if close:  # an unread body would be taken for the next request
        headers.append(_CLOSE)
    await send({"type": "http.response.start", "status": code, "headers": headers})
    await send({"type": "http.response.body", "body": data})


def build_app(
    target: ControlTarget,
    share: StatusShare[Any],
    *,
    token: str | None,
    stopping: asyncio.Event,
    live_poll_s: float | None = None,
    live_heartbeat_s: float | None = None,
    console: Path | None = None,
    with_console: bool = True,
    offload: Offload = run_in_threadpool,
) -> ASGIApp:
    """The application; ``stopping`` set ends the live streams (the server is going).

    ``live_poll_s`` and ``live_heartbeat_s`` default to :data:`LIVE_POLL_S` and
    :data:`LIVE_HEARTBEAT_S`; ``console`` to the installed console's folder, if any
    (``with_console`` False: none);
    ``offload`` runs every call into the target on a worker thread.
    """
    poll_s = LIVE_POLL_S if live_poll_s is None else live_poll_s
    heartbeat_s = LIVE_HEARTBEAT_S if live_heartbeat_s is None else live_heartbeat_s
    assets = docs_assets_dir()
    app = FastAPI(
        title="bbv-scheduler control API",
        version="1",
        description="The engine's control API; docs/api.md tells every rule.",
        docs_url=None,
        redoc_url=None,
        responses=_ERRORS,
    )

    def peer(request: Request) -> str:
        return request.client.host if request.client else "unknown"

    def actor_text(given: str | None, request: Request) -> str:
        return f"api client {peer(request)}" if given is None else f"{given} via {peer(request)}"

    async def body_of(request: Request, model: type[M]) -> M:
        if request.url.path not in _BODY_OPTIONAL and request.headers.get("content-length") is None:
            raise HeadRefused(
                Refusal(411, "a Content-Length is required (the body is a JSON object)")
            )
        return models.parse_body(model, await request.body())

    async def call(fn: Callable[..., dict[str, Any]], *args: Any) -> Response:
        """A command on a worker thread; the next status is a fresh build, whatever the
        outcome (a refused command may still have changed something)."""
        try:
            answer = await offload(fn, *args)
        finally:
            share.invalidate()
        return json_response(200, answer)

    def post(
        path: str, model: type[BaseModel], answer: type[BaseModel], summary: str
    ) -> Callable[[Endpoint], Endpoint]:
        return app.post(
            path,
            summary=summary,
            response_class=Response,
            responses={200: {"model": answer, "description": "done"}},
            openapi_extra={
                "requestBody": {
                    "required": path not in _BODY_OPTIONAL,
                    "content": {"application/json": {"schema": model.model_json_schema()}},
                }
            },
        )

    # --- handlers of what is refused ---------------------------------------------------

    @app.exception_handler(HeadRefused)
    async def _head(request: Request, err: HeadRefused) -> Response:
        return refused_response(err.refused)

    @app.exception_handler(BbvError)
    async def _bbv(request: Request, err: BbvError) -> Response:
        return json_response(status_of(err), {"error": str(err)})

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, err: StarletteHTTPException) -> Response:
        text, headers = str(err.detail), dict(err.headers or {})
        if err.status_code in (404, 405):
            # Refused before its body was read: the connection ends (docs/api.md).
            text = f"no {request.method} {request.url.path}; see docs/api.md"
            headers["Connection"] = "close"
        return json_response(err.status_code, {"error": text}, headers)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, err: RequestValidationError) -> Response:
        first = err.errors()[0] if err.errors() else {"loc": (), "msg": "invalid request"}
        where = ".".join(str(p) for p in first["loc"][1:]) or "request"
        return json_response(400, {"error": f"{where}: {first['msg']}"})

    @app.exception_handler(ClientDisconnect)
    async def _gone(request: Request, err: ClientDisconnect) -> Response:
        # The gate has logged the connection's end; no one is left to read this.
        return Response(status_code=400)

    @app.exception_handler(Exception)
    async def _bug(request: Request, err: Exception) -> Response:
        log.error("control API: %s %s failed", request.method, request.url.path, exc_info=err)
        return json_response(500, {"error": f"internal error: {type(err).__name__}: {err}"})

    # --- reading -------------------------------------------------------------------------

    @app.get(
        "/status",
        summary="cameras (owner, tour and step, next step, relays, last frame) and buses",
        response_class=Response,
        responses={200: {"model": models.StatusAnswer, "description": "the engine now"}},
    )
    async def status() -> Response:
        return json_response(200, await share.snapshot(offload))

    @app.get(
        "/metrics",
        summary="Prometheus text exposition (docs/metrics.md)",
        response_class=Response,
        responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}},
    )
    async def metrics() -> Response:
        if not isinstance(target, MetricsTarget):
            return json_response(404, {"error": "this engine serves no metrics"})
        body, content_type = await offload(target.metrics)
        return Response(body, media_type=content_type)

    @app.get(
        "/timeline.svg",
        summary="the day's timeline as SVG (today if no day)",
        response_class=Response,
        responses={200: {"content": {"image/svg+xml": {"schema": {"type": "string"}}}}},
    )
    async def timeline(
        day: Annotated[
            str | None,
            Query(pattern=r"^[0-9]{4}-[0-9]{2}-[0-9]{2}$", description="YYYY-MM-DD; or today"),
        ] = None,
    ) -> Response:
        if not isinstance(target, TimelineTarget):
            return json_response(404, {"error": "this engine serves no timeline"})
        try:
            which = None if day is None else date.fromisoformat(day)
        except ValueError as err:
            raise ControlError(f"day {day!r} is no date: {err}") from err
        svg = await offload(target.timeline_svg, which)
        return Response(svg, media_type="image/svg+xml")

    @app.get(
        "/log",
        summary="the audit log, relay journal and runs, newest first",
        response_class=Response,
        responses={200: {"model": models.LogAnswer, "description": "the entries"}},
    )
    async def log_entries(
        limit: Annotated[int, Query(ge=1, le=1000)] = 100,
        camera: Annotated[str | None, Query(max_length=64)] = None,
        kind: Literal["audit", "relay", "run"] | None = None,
    ) -> Response:
        if not isinstance(target, LogTarget):
            return json_response(404, {"error": "this engine serves no log"})
        entries = await offload(target.log_entries, limit, camera, kind)
        return json_response(200, {"entries": entries})

    @app.get(
        "/live",
        summary=(
            "Server-Sent Events: `status` (the JSON of GET /status) when it changes; "
            "`log` (an entry of GET /log, `id:` its seq) as it is recorded"
        ),
        response_class=StreamingResponse,
        responses={200: {"content": {"text/event-stream": {"schema": {"type": "string"}}}}},
    )
    async def live(
        request: Request,
        after: Annotated[
            int | None,
            Query(ge=0, description="the seq of the last log entry seen (or Last-Event-ID)"),
        ] = None,
    ) -> StreamingResponse:
        seen = _last_event_id(request.headers.get("last-event-id"))
        logs = target if isinstance(target, LiveLogTarget) else None
        return StreamingResponse(
            _live(
                share,
                offload,
                stopping,
                poll_s,
                heartbeat_s,
                logs=logs,
                after=seen if seen is not None else after,
            ),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    # --- commands ------------------------------------------------------------------------

    @post("/control", models.ControlBody, models.CommandAnswer, "a manual command")
    async def control(request: Request) -> Response:
        from scheduler.protocol import parse_command

        body = await body_of(request, models.ControlBody)
        actor = actor_text(body.actor, request)
        try:
            command = parse_command(body.command)
        except BbvError as err:
            raise ControlError(str(err)) from err
        return await call(target.manual, body.camera, command, body.for_, actor)

    @post("/hold", models.HoldBody, models.CommandAnswer, "keep tours and jobs off a camera")
    async def hold(request: Request) -> Response:
        body = await body_of(request, models.HoldBody)
        return await call(target.hold, body.camera, body.for_, actor_text(body.actor, request))

    @post("/release", models.ReleaseBody, models.CommandAnswer, "end manual control now")
    async def release(request: Request) -> Response:
        body = await body_of(request, models.ReleaseBody)
        return await call(target.release, body.camera, actor_text(body.actor, request))

    @post("/reload", models.ReloadBody, models.ReloadAnswer, "re-read the definitions")
    async def reload(request: Request) -> Response:
        await body_of(request, models.ReloadBody)  # an actor, if any, must be valid
        return await call(target.reload)

    @post("/pause", models.PauseBody, models.CamerasAnswer, "take cameras from their tours")
    async def pause(request: Request) -> Response:
        body = await body_of(request, models.PauseBody)
        actor = actor_text(body.actor, request)
        return await call(target.pause, body.cameras, body.for_, actor)

    @post("/resume", models.ResumeBody, models.CamerasAnswer, "end a pause")
    async def resume(request: Request) -> Response:
        body = await body_of(request, models.ResumeBody)
        return await call(target.unpause, body.cameras, actor_text(body.actor, request))

    @post("/events/{name}", models.EventBody, models.EventAnswer, "an event on or off")
    async def event(request: Request, name: str) -> Response:
        if not 0 < len(name) <= models.MAX_EVENT_NAME or not name.isprintable():
            raise ControlError(
                f"an event name is printable text of at most {models.MAX_EVENT_NAME} characters"
            )
        body = await body_of(request, models.EventBody)
        actor = actor_text(body.actor, request)
        return await call(target.event, name, body.state == "on", actor)

    def switch(enabled: bool) -> Callable[[Request, str], Awaitable[Response]]:
        async def handler(request: Request, name: str) -> Response:
            if not 0 < len(name) <= models.MAX_EVENT_NAME or not name.isprintable():
                raise ControlError(
                    f"a tour name is printable text of at most {models.MAX_EVENT_NAME} characters"
                )
            body = await body_of(request, models.SwitchBody)
            return await call(target.set_enabled, name, enabled, actor_text(body.actor, request))

        return handler

    for verb, on in (("enable", True), ("disable", False)):
        summary = f"{verb} a tour, job or alarm where the definitions are kept"
        post(f"/tours/{{name}}/{verb}", models.SwitchBody, models.SwitchAnswer, summary)(switch(on))

    # --- the browser's session -----------------------------------------------------------

    @post("/login", models.LoginBody, models.OkAnswer, "check the token; set it as a cookie")
    async def login(request: Request) -> Response:
        body = await body_of(request, models.LoginBody)
        if token is not None and not same_token(body.token, token):
            return json_response(401, {"error": "wrong API token"})
        # Percent-encoded, so that any token fits a cookie (a usual one is unchanged).
        cookie = f"{COOKIE}={quote(body.token, safe='')}; HttpOnly; SameSite=Strict; Path=/"
        return json_response(200, {"ok": True}, {"Set-Cookie": cookie})

    @post("/logout", models.Body, models.OkAnswer, "forget the token cookie")
    async def logout(request: Request) -> Response:
        await body_of(request, models.Body)
        cookie = f"{COOKIE}=; Max-Age=0; HttpOnly; SameSite=Strict; Path=/"
        return json_response(200, {"ok": True}, {"Set-Cookie": cookie})

    # --- pages -----------------------------------------------------------------------------

    if assets is not None:
        app.mount("/docs/assets", StaticFiles(directory=assets), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        if assets is None:
            return get_swagger_ui_html(openapi_url="/openapi.json", title=app.title)
        return get_swagger_ui_html(
            openapi_url="/openapi.json",
            title=app.title,
            swagger_js_url="/docs/assets/swagger-ui-bundle.js",
            swagger_css_url="/docs/assets/swagger-ui.css",
            swagger_favicon_url="/docs/assets/favicon.png",
        )

    folder = console if console is not None else console_dir() if with_console else None
    if folder is not None:
        app.mount("/console", StaticFiles(directory=folder, html=True), name="console")

        @app.get("/", include_in_schema=False)
        async def root() -> RedirectResponse:
            return RedirectResponse("/console/", status_code=307)

    app.openapi_schema = _without_422(app.openapi())
    return _Guard(app, token, share, offload)


def _last_event_id(text: str | None) -> int | None:
    """The seq a reconnecting EventSource says it saw last (anything else: none)."""
    if text is None or not text.strip().isdigit():
        return None
    return int(text.strip())


async def _live(
    share: StatusShare[Any],
    offload: Offload,
    stopping: asyncio.Event,
    poll_s: float,
    heartbeat_s: float,
    *,
    logs: LiveLogTarget | None = None,
    after: int | None = None,
) -> AsyncIterator[bytes]:
    """``event: status`` at once and whenever the snapshot changes; ``event: log`` for
    every entry of ``logs`` recorded after ``after`` (None: from now), its ``id:`` its
    seq, preceded by ``event: missed`` when entries after ``after`` are no longer kept;
    a heartbeat comment every ``heartbeat_s``; the end as soon as ``stopping`` is set."""
    loop = asyncio.get_running_loop()
    last: bytes | None = None
    beat = loop.time()
    seq = after
    while not stopping.is_set():
        if logs is not None:
            entries, newest = await offload(logs.log_since, seq)
            if missed(seq, entries, newest):
                gap = encode({"after": seq, "first": entries[0]["seq"] if entries else None})
                yield b"event: missed\ndata: " + gap.rstrip(b"\n") + b"\n\n"
            for entry in entries:
                data = encode(entry).rstrip(b"\n")
                yield b"id: %d\nevent: log\ndata: %s\n\n" % (entry["seq"], data)
            if seq is None:
                # Where the feed stands: a reconnect resumes there (Last-Event-ID).
                yield b"id: %d\n\n" % newest
            seq = newest
        data = await share.snapshot(offload)
        if data != last:
            last = data
            yield b"event: status\ndata: " + data.rstrip(b"\n") + b"\n\n"
        if loop.time() - beat >= heartbeat_s:
            beat = loop.time()
            yield b": heartbeat\n\n"
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stopping.wait(), timeout=min(poll_s, heartbeat_s))


def _without_422(document: dict[str, Any]) -> dict[str, Any]:
    """The API answers 400, never 422: FastAPI's own validation answers are turned into
    ours (see the handler), so they leave the document."""
    for operations in document.get("paths", {}).values():
        for operation in operations.values():
            operation.get("responses", {}).pop("422", None)
    schemas = document.get("components", {}).get("schemas", {})
    for name in ("HTTPValidationError", "ValidationError"):
        schemas.pop(name, None)
    return document
