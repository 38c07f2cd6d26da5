"""What a person gives the control API on the command line: its address, the token rule
for it, and durations such as ``10s`` (the one grammar of :mod:`scheduler.tour.duration`).

Here rather than in :mod:`scheduler.engine.control`, because ``bbv run`` checks its
``--api`` and ``--duration`` before it switches relays off, and the control module
imports ``http.server`` and ``urllib.request``: 88 ms of imports (``-X importtime``)
ahead of OFFs that now leave about 0.17 s after the process starts
(``bench/startup.py``).
"""

from __future__ import annotations

import ipaddress
from datetime import timedelta

from scheduler.errors import ControlError, DurationError
from scheduler.tour.duration import parse_duration

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 7457
TOKEN_ENV = "BBV_API_TOKEN"
API_ENV = "BBV_API"

MAX_FOR = timedelta(days=7)


def parse_seconds(value: object, field: str = "for") -> float:
    """A duration above 0s and at most 7 days in the one grammar (``10s``, ``1m30s``,
    ``500ms``; :mod:`scheduler.tour.duration`), in seconds; bare numbers are refused."""
    try:
        return parse_duration(value, field, positive=True, most=MAX_FOR).total_seconds()
    except DurationError as err:
        raise ControlError(str(err)) from err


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
