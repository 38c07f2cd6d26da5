"""What a person gives the control API on the command line: its address, the token rule
for it, and durations such as ``10s``.

Here rather than in :mod:`scheduler.engine.control`, because ``bbv run`` checks its
``--api`` and ``--duration`` before it switches relays off, and the control module
imports ``http.server`` and ``urllib.request``: 88 ms of imports (``-X importtime``)
ahead of OFFs that now leave about 0.17 s after the process starts
(``bench/startup.py``).
"""

from __future__ import annotations

import ipaddress
import re

from scheduler.errors import ControlError

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 7457
TOKEN_ENV = "BBV_API_TOKEN"
API_ENV = "BBV_API"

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


def require_token(host: str, token: str | None) -> None:
    """Refuse an API bound beyond loopback without a token."""
    if not is_loopback(host) and not token:
        raise ControlError(
            f"the control API on {host} would be reachable from the network: give a token "
            f"(--api-token or {TOKEN_ENV}) or bind 127.0.0.1"
        )
