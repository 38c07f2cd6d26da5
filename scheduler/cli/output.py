"""Printing helpers shared by the command groups: JSON lines, plain lines, and the
one way the CLI writes a time.

Every time a command prints for people goes through :func:`format_time`: the time of
day in the site's zone with the zone's abbreviation (``22:10 GMT``), the date in front
only when it is not today there (``2026-03-30 01:30 BST``). ``--utc`` swaps the site's
zone for UTC (:func:`display_zone`). JSON keeps ISO 8601 instants with their offset.
"""

from __future__ import annotations

import json
import sys
from datetime import UTC, datetime, tzinfo
from typing import Any, Literal
from zoneinfo import ZoneInfo

Precision = Literal["auto", "minutes", "seconds", "ms"]

_CLOCKS = {"minutes": "%H:%M", "seconds": "%H:%M:%S", "ms": "%H:%M:%S"}


def emit_json(obj: Any) -> None:
    """One JSON object on one line of stdout."""
    sys.stdout.write(json.dumps(obj, sort_keys=True, default=str) + "\n")


def emit(line: str) -> None:
    sys.stdout.write(line + "\n")


def warn(line: str) -> None:
    sys.stderr.write(line + "\n")


def display_zone(site: tzinfo | None, utc: bool = False) -> tzinfo:
    """The zone times print in: UTC with ``--utc`` or when the site has none."""
    return ZoneInfo("UTC") if utc or site is None else site


def zone_name(local: datetime) -> str:
    """The zone's abbreviation at ``local`` (GMT, BST, UTC); a zone with none, whose
    tzdata name is a bare offset such as ``-03``, reads ``UTC-03``."""
    name = local.tzname() or "UTC"
    return f"UTC{name}" if name[:1] in "+-" else name


def format_time(
    instant: datetime,
    zone: tzinfo,
    *,
    now: datetime,
    precision: Precision = "auto",
) -> str:
    """``instant`` for people: ``HH:MM ZZZ`` in ``zone``, ``YYYY-MM-DD HH:MM ZZZ`` when
    its date there is not ``now``'s.

    ``precision`` picks minutes, seconds or milliseconds; ``auto`` shows seconds only
    when the instant has some (sun times do). A naive ``instant`` is taken as UTC.
    ``now`` is an argument, not read here, so the caller's clock decides what today is.
    """
    if instant.tzinfo is None:
        instant = instant.replace(tzinfo=UTC)
    local = instant.astimezone(zone)
    if precision == "auto":
        precision = "seconds" if local.second else "minutes"
    text = local.strftime(_CLOCKS[precision])
    if precision == "ms":
        text += f".{local.microsecond // 1000:03d}"
    if local.date() != now.astimezone(zone).date():
        text = f"{local:%Y-%m-%d} {text}"
    return f"{text} {zone_name(local)}"
