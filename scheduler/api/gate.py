"""The connection gate: uvicorn's HTTP/1.1 protocol, with a guard in front of its parser.

uvicorn reads a request's head with no deadline (a client that never finishes its
headers holds its connection for good), answers malformed heads in plain text, and
counts connections only once a head is in. :class:`Gate` subclasses uvicorn's
``H11Protocol`` and takes each request's bytes first:

- **one deadline per request**: from the connection (or the previous answer on a
  kept-alive one) until the request's last body byte, ``request_timeout`` seconds
  (a timer on the event loop, not a per-read timeout, so a client trickling a byte
  at a time is cut off too). A request cut off after it sent something is answered
  ``408``; an idle connection is closed. With asyncio a waiting connection holds no
  thread, but it holds a socket and memory, hence the bound;
- **the head is bounded** before uvicorn sees it: the request line to
  :data:`MAX_REQUEST_LINE` (``414``), the head to :data:`MAX_HEAD` and
  :data:`MAX_HEADERS` headers (``431``), a version of HTTP/1.x (``505``), a request
  line and headers of the lawful shape (``400``);
- **the token and the length are checked on the head** (:mod:`.guard`), before the
  route and before a byte of the body is read (and before a ``100 Continue``, which
  uvicorn sends only when the application first reads the body);
- **at most** ``max_connections`` at once: the next one is answered ``503`` at once,
  without waiting for its request;
- every answer the gate gives is the API's JSON, with ``Connection: close``; the gate
  then half-closes and drops what else arrives, so the client reads the answer
  before the connection ends (closing on unread bytes would reset it);
- pipelined requests are held until the answer before them is out, and each passes
  the gate in turn.

What passes is fed to uvicorn unchanged, but for a ``Host`` header added to an
HTTP/1.1 request without one (h11 refuses those; the API never needed one).
"""

from __future__ import annotations

import asyncio
import http
import logging
import math
import re
from dataclasses import dataclass, field
from typing import Any

from uvicorn.config import Config
from uvicorn.protocols.http.h11_impl import H11Protocol
from uvicorn.server import ServerState

from scheduler.api.guard import Refusal, declared_length, refusal
from scheduler.clock import Clock
from scheduler.engine.control import MAX_BODY, MAX_HEAD, MAX_HEADERS, MAX_REQUEST_LINE, encode

log = logging.getLogger("scheduler.engine.control")

_END = re.compile(rb"\r?\n\r?\n")
_TOKEN = re.compile(r"[!#$%&'*+\-.^_`|~0-9A-Za-z]+")
_VERSION = re.compile(r"HTTP/([0-9])\.([0-9])")
LINGER_S = 1.0  # how long a refused connection may take to read its answer and close


@dataclass
class GateState:
    """What every connection of one server shares."""

    token: str | None
    max_connections: int
    request_timeout: float
    clock: Clock
    open: int = 0
    refused: int = 0
    members: set[Gate] = field(default_factory=set)
    warned_at: float = -math.inf


@dataclass(frozen=True)
class _Head:
    method: str
    path: str
    version: str
    headers: list[tuple[str, str]]


def parse_head(raw: bytes) -> _Head | Refusal:
    """A complete request line and headers (without the blank line), or why not."""
    lines = raw.decode("latin-1").split("\n")
    request_line = lines[0].rstrip("\r")
    words = request_line.split(" ")
    if len(words) != 3 or not _TOKEN.fullmatch(words[0]):
        return Refusal(400, f"Bad request line {request_line[:40]!r}")
    method, target, version = words
    match = _VERSION.fullmatch(version)
    if match is None:
        return Refusal(400, f"Bad request version {version[:16]!r}")
    if match.group(1) != "1":
        return Refusal(505, f"Invalid HTTP version ({match.group(1)}.{match.group(2)})")
    if not target.startswith("/"):
        return Refusal(400, f"Bad request target {target[:40]!r}: a path such as /status")
    headers: list[tuple[str, str]] = []
    for line in lines[1:]:
        text = line.rstrip("\r")
        name, colon, value = text.partition(":")
        if not colon or not _TOKEN.fullmatch(name):
            return Refusal(400, f"Bad header line {text[:40]!r}")
        headers.append((name.lower(), value.strip()))
    return _Head(method, target.split("?", 1)[0], version, headers)


def _partial_refusal(head: bytes | bytearray) -> Refusal | None:
    """What a head refused before it is even complete: too long a line, too many lines."""
    first = head.find(b"\n")
    if (first == -1 and len(head) > MAX_REQUEST_LINE) or first > MAX_REQUEST_LINE + 1:
        return Refusal(414, f"request line above {MAX_REQUEST_LINE} bytes")
    if head.count(b"\n") - 1 > MAX_HEADERS:
        return Refusal(431, f"Too many headers (more than {MAX_HEADERS})")
    if len(head) > MAX_HEAD:
        return Refusal(431, f"request line and headers above {MAX_HEAD} bytes")
    return None


class Gate(H11Protocol):
    """One connection: the guard (see the module) in front of uvicorn's h11 protocol."""

    state: GateState  # set on the subclass :func:`gate_for` makes, one per server

    def __init__(
        self,
        config: Config,
        server_state: ServerState,
        app_state: dict[str, Any],
        _loop: asyncio.AbstractEventLoop | None = None,
    ) -> None:
        super().__init__(config, server_state, app_state, _loop)
        self._phase = "head"  # head | body | whole (awaiting its answer) | done | refused
        self._head = bytearray()
        self._pending = bytearray()  # what came after a request before its answer went
        self._body_left = 0
        self._length = 0
        self._timer: asyncio.TimerHandle | None = None
        self._accepted = False
        self._eof = False
        self._peer = "unknown"

    # --- the connection -------------------------------------------------------------------

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        state = self.state
        state.members.add(self)
        peer = transport.get_extra_info("peername")
        self._peer = str(peer[0]) if isinstance(peer, tuple) else str(peer)
        if state.open >= state.max_connections:
            self.transport = transport
            self._refuse_full()
            return
        state.open += 1
        self._accepted = True
        super().connection_made(transport)
        self._arm()

    def connection_lost(self, exc: Exception | None) -> None:
        self.state.members.discard(self)
        self._disarm()
        if not self._accepted:
            return
        # The slot is free before the socket closes (asyncio closes it after this).
        self.state.open -= 1
        self._accepted = False
        in_flight = self._phase in ("body", "whole") or (
            self._phase == "head" and bool(self._head.strip())
        )
        if exc is not None or in_flight:
            reason = type(exc).__name__ if exc is not None else "closed before its answer"
            log.debug("control API: %s went away (%s)", self._peer, reason)
        super().connection_lost(exc)

    def eof_received(self) -> bool:  # type: ignore[override]
        """The client has sent all it will. Its last request is still answered."""
        if self._phase == "refused" or not self._accepted:
            return False
        self._eof = True
        if self._phase == "head":
            if not self._head.strip():
                return False  # between requests: nothing asked, nothing to answer
            # A head ended by the end of input is complete (as http.server took it).
            self._take_head(b"\r\n\r\n" if not self._head.endswith(b"\n") else b"\r\n")
        elif self._phase == "body":
            got = self._length - self._body_left
            self._refuse(Refusal(400, f"the body ended after {got} of {self._length} bytes"))
            return True
        if self.cycle is not None and not self.cycle.response_started:
            self.cycle.keep_alive = False
        return True

    def data_received(self, data: bytes) -> None:
        self._unset_keepalive_if_required()
        if self._phase == "refused":
            return  # dropped while the answer drains (bounded by LINGER_S)
        if self._phase in ("whole", "done"):
            self._pending += data
            if len(self._pending) > MAX_HEAD + MAX_BODY:
                self.flow.pause_reading()
            return
        if self._phase == "body":
            self._take_body(bytes(data))
            return
        self._take_head(data)

    def on_response_complete(self) -> None:
        self._phase = "done"
        super().on_response_complete()
        if self.transport.is_closing():
            return
        if self._eof:
            self.transport.close()
            return
        self._arm()
        if self._pending:
            data, self._pending = bytes(self._pending), bytearray()
            self.flow.resume_reading()
            self._take_head(data)

    def send_400_response(self, msg: str) -> None:
        """What h11 refuses that the gate let through, in the API's JSON."""
        self._refuse(Refusal(400, "Bad request: not valid HTTP/1.1"))

    def shutdown(self) -> None:
        self._disarm()
        super().shutdown()

    # --- a request, byte by byte -------------------------------------------------------------

    def _take_head(self, data: bytes | bytearray) -> None:
        self._head += data
        end = _END.search(self._head)
        raw = self._head if end is None else self._head[: end.start()]
        refused = _partial_refusal(raw)
        if refused is not None:
            self._refuse(refused)
            return
        if end is None:
            if len(self._head) > MAX_HEAD:
                self._refuse(Refusal(431, f"request line and headers above {MAX_HEAD} bytes"))
            return
        rest = bytes(self._head[end.end() :])
        head = parse_head(bytes(raw))
        if isinstance(head, Refusal):
            self._refuse(head)
            return
        refused = refusal(head.path, head.headers, self.state.token)
        if refused is not None:
            self._refuse(refused)
            return
        length, _ = declared_length(head.headers)
        fed = bytes(raw)
        if head.version == "HTTP/1.1" and not any(k == "host" for k, _ in head.headers):
            host = self.server[0] if self.server else "localhost"
            fed += f"\r\nHost: {host}".encode("latin-1")
        self._head = bytearray()
        self._length = self._body_left = length or 0
        self._phase = "body" if self._body_left else "whole"
        if self._phase == "whole":
            self._disarm()  # the request is whole: its deadline is met
        super().data_received(fed + b"\r\n\r\n")
        if rest:
            if self._phase == "body":
                self._take_body(rest)
            else:
                self._pending += rest

    def _take_body(self, data: bytes) -> None:
        part, rest = data[: self._body_left], data[self._body_left :]
        self._body_left -= len(part)
        if self._body_left == 0:
            self._phase = "whole"
            self._disarm()
        if rest:
            self._pending += rest
        if part:
            super().data_received(part)

    # --- deadlines and refusals ----------------------------------------------------------------

    def _arm(self) -> None:
        self._disarm()
        self._phase = "head"
        self._head = bytearray()
        self._timer = self.loop.call_later(self.state.request_timeout, self._expired)

    def _disarm(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _expired(self) -> None:
        self._timer = None
        if self.transport.is_closing() or self._phase not in ("head", "body"):
            return
        if self._phase == "head" and not self._head.strip():
            self.transport.close()  # it asked nothing: nothing to answer
            return
        if self.cycle is not None and self.cycle.response_started:
            self.transport.close()
            return
        timeout = self.state.request_timeout
        self._refuse(Refusal(408, f"the request did not arrive within {timeout:g} s"))

    def _refuse_full(self) -> None:
        state = self.state
        state.refused += 1
        now = state.clock.monotonic()
        if now - state.warned_at >= 60:
            state.warned_at = now
            log.warning(
                "control API: %d connections open, the most it serves; refusing %s "
                "(and others for a minute without saying)",
                state.max_connections,
                self._peer,
            )
        self._refuse(
            Refusal(
                503,
                f"the control API serves {state.max_connections} connections at once; retry",
                {"Retry-After": "1"},
            )
        )

    def _refuse(self, refused: Refusal) -> None:
        """Answer now, in JSON, and end the connection once the client has read it."""
        self._phase = "refused"
        self._disarm()
        cycle = self.cycle
        if cycle is not None and not cycle.response_complete:
            cycle.disconnected = True  # the application, if it runs, answers no one
            cycle.message_event.set()
        body = encode({"error": refused.message})
        lines = [
            f"HTTP/1.1 {refused.code} {http.HTTPStatus(refused.code).phrase}",
            "Content-Type: application/json",
            f"Content-Length: {len(body)}",
            *(f"{name}: {value}" for name, value in refused.headers.items()),
            "Connection: close",
        ]
        transport = self.transport
        if transport.is_closing():
            return
        transport.write(("\r\n".join(lines) + "\r\n\r\n").encode("latin-1") + body)
        if transport.can_write_eof():
            transport.write_eof()
        self._timer = self.loop.call_later(LINGER_S, transport.close)


def gate_for(state: GateState) -> type[Gate]:
    """The protocol class of one server (uvicorn makes one instance per connection)."""
    return type("ServerGate", (Gate,), {"state": state})
