"""What a request's head alone decides: the token, and whether its body may be read.

Pure: a head is a method, a path and its header pairs. The connection gate
(:mod:`.gate`) asks this before uvicorn's HTTP parser sees a byte, and the application
(:mod:`.app`) asks again for requests that reach it another way (in-process tests), so
the two cannot disagree.
"""

from __future__ import annotations

import hmac
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from urllib.parse import unquote

from scheduler.engine.control import MAX_BODY

COOKIE = "bbv_token"
# What a browser may fetch without the token: the page itself and its assets, which
# show nothing of the engine, and the login that sets the cookie.
PUBLIC = frozenset({"/", "/login", "/logout"})
PUBLIC_PREFIX = "/console"
UNAUTHORISED = "missing or wrong API token (Authorization: Bearer ... or the bbv_token cookie)"
_DIGITS = re.compile(r"[0-9]{1,19}")

Headers = Iterable[tuple[str, str]]  # (lower-case name, value)


@dataclass(frozen=True)
class Refusal:
    """An answer given from the head alone; the connection is closed after it."""

    code: int
    message: str
    headers: dict[str, str] = field(default_factory=dict)


def is_public(path: str) -> bool:
    return path in PUBLIC or path == PUBLIC_PREFIX or path.startswith(PUBLIC_PREFIX + "/")


def same_token(given: str, token: str) -> bool:
    """Constant-time: how much of a guess is right does not show in the time taken."""
    return hmac.compare_digest(given.encode(), token.encode())


def cookie_value(headers: Headers, name: str = COOKIE) -> str | None:
    for key, value in headers:
        if key != "cookie":
            continue
        for part in value.split(";"):
            k, sep, v = part.strip().partition("=")
            if sep and k == name:
                return unquote(v.strip().strip('"'))  # /login percent-encodes it
    return None


def authorised(headers: Headers, token: str | None) -> bool:
    """A bearer token or the ``bbv_token`` cookie (browsers' EventSource sends no headers)."""
    if token is None:
        return True
    pairs = list(headers)
    for key, value in pairs:
        if key == "authorization":
            scheme, _, given = value.partition(" ")
            if scheme.lower() == "bearer" and same_token(given.strip(), token):
                return True
    cookie = cookie_value(pairs)
    return cookie is not None and same_token(cookie, token)


def declared_length(headers: Headers) -> tuple[int | None, Refusal | None]:
    """The body's length from the head, or why the body will not be read at all.

    ``None`` without a refusal: the head declares no length (no body, RFC 9112 6.3).
    """
    values: set[str] = set()
    for key, value in headers:
        if key == "transfer-encoding":
            return None, Refusal(411, "send the body with a Content-Length (no Transfer-Encoding)")
        if key == "content-length":
            values.add(value.strip())
    if not values:
        return None, None
    if len(values) > 1:
        return None, Refusal(400, "conflicting Content-Length headers")
    (text,) = values
    # int() would take "+5", " 5" and "1_0"; a length is digits only.
    if not _DIGITS.fullmatch(text):
        return None, Refusal(400, f"Content-Length must be a number of bytes, got {text[:24]!r}")
    length = int(text)
    if length > MAX_BODY:
        return None, Refusal(413, f"request body of {length} bytes, above {MAX_BODY}")
    return length, None


def refusal(path: str, headers: Headers, token: str | None) -> Refusal | None:
    """The token first (before the route, before the body), then the declared length."""
    pairs = list(headers)
    if not is_public(path) and not authorised(pairs, token):
        return Refusal(401, UNAUTHORISED, {"WWW-Authenticate": 'Bearer realm="bbv"'})
    return declared_length(pairs)[1]
