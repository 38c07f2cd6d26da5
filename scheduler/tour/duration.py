"""The one duration grammar: every command-line flag, tour file field and control API body.

::

    500ms   10s   1.5s   2m   1h30m   1d

Units d, h, m, s and ms, in that order, each at most once; only seconds take decimals,
up to three (durations have millisecond resolution); case and spaces do not matter.

A bare number is refused wherever it is written, and the message says what to write
instead (``write 10s``). No place guesses a unit: in a tour file ``repeat: 3`` is three
rounds, ``every: 15`` could be meant as seconds or minutes, and a flag that took bare
seconds where a field refuses them would teach the wrong habit. A minus sign is refused
too: no duration counts backwards (a sun offset carries its sign outside the duration).

Limits belong to each flag or field (``at most 7d``), and :func:`parse_duration` words
every one the same way. This module imports only ``re``, ``math``, ``datetime`` and the
error root, and ``scheduler.tour`` itself imports nothing: ``bbv run`` checks its flags
before it switches relays off, and the control API checks its bodies, without pydantic.
"""

from __future__ import annotations

import math
import re
from datetime import timedelta

from scheduler.errors import DurationError

__all__ = ["DURATION_HELP", "format_duration", "is_negative", "ms", "parse_duration"]

DURATION_HELP = "write a duration with units, such as 500ms, 10s, 2m, 1h30m or 1d"

_DURATION_RE = re.compile(
    r"(?:(\d+)d)?(?:(\d+)h)?(?:(\d+)m(?!s))?(?:(\d+(?:\.\d{1,3})?)s)?(?:(\d+)ms)?"
)
_NUMBER_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)")


def ms(value: timedelta) -> int:
    """Whole milliseconds of ``value`` (durations are kept at that resolution)."""
    return (value.days * 86_400 + value.seconds) * 1000 + value.microseconds // 1000


def _cleaned(text: str) -> str:
    return text.strip().lower().replace(" ", "")


def _matches(text: str) -> re.Match[str] | None:
    match = _DURATION_RE.fullmatch(text)
    return match if match is not None and any(match.groups()) else None


def is_negative(text: str) -> bool:
    """Whether ``text`` is a duration of the grammar with a minus sign before it."""
    cleaned = _cleaned(text)
    return cleaned.startswith("-") and _matches(cleaned[1:]) is not None


def _read(value: object, what: str) -> timedelta:
    """``value`` in the grammar -> a timedelta of whole milliseconds, or the one message."""
    if isinstance(value, timedelta):
        if value < timedelta(0):
            raise DurationError(f"{what} must not be negative")
        return timedelta(milliseconds=ms(value))
    if isinstance(value, str):
        text = _cleaned(value)
        match = _matches(text)
        if match is not None:
            days, hours, minutes, seconds, millis = match.groups()
            return timedelta(
                days=int(days or 0),
                hours=int(hours or 0),
                minutes=int(minutes or 0),
                milliseconds=round(float(seconds or 0) * 1000) + int(millis or 0),
            )
        if is_negative(text):
            raise DurationError(f"{what} {value!r} must not be negative")
        if _NUMBER_RE.fullmatch(text) is None:
            raise DurationError(f"{what} {value!r} is not a duration; {DURATION_HELP}")
        number: float = float(text)
    elif isinstance(value, int | float) and not isinstance(value, bool):
        number = value
    else:
        raise DurationError(f"{what} {value!r} is not a duration; {DURATION_HELP}")
    if not math.isfinite(number):
        raise DurationError(f"{what} {value!r} is not a duration; {DURATION_HELP}")
    if number < 0:
        raise DurationError(f"{what} {value!r} must not be negative, and has no unit")
    example = _seconds_text(number) if number < 1e9 else "10s"
    raise DurationError(f"{what} {value!r} has no unit; write {example}, or {DURATION_HELP}")


def _seconds_text(number: float) -> str:
    """``12`` -> ``"12s"``, ``1.25`` -> ``"1.25s"``: a bare number with the unit it lacks."""
    return f"{number:.3f}".rstrip("0").rstrip(".") + "s"


def parse_duration(
    value: object,
    what: str = "duration",
    *,
    positive: bool = False,
    least: timedelta | None = None,
    most: timedelta | None = None,
) -> timedelta:
    """``"1h30m"``, ``"2.5s"``, ``"250ms"`` -> a timedelta, or :class:`DurationError`.

    ``what`` opens the message (a flag, ``duration`` in files, ``for`` in API bodies);
    ``positive`` refuses zero, ``least`` and ``most`` bound the value (both included).
    """
    parsed = _read(value, what)
    written = format_duration(value) if isinstance(value, timedelta) else value
    if positive and not parsed:
        raise DurationError(f"{what} {written!r} must be longer than 0s")
    if least is not None and parsed < least:
        raise DurationError(f"{what} {written!r} is shorter than {format_duration(least)}")
    if most is not None and parsed > most:
        raise DurationError(f"{what} {written!r} is longer than {format_duration(most)}")
    return parsed


def format_duration(value: timedelta) -> str:
    """The shortest text :func:`parse_duration` reads back as ``value`` (``"1h30m"``)."""
    total = ms(value)
    if total == 0:
        return "0s"
    if total < 1000:
        return f"{total}ms"
    parts: list[str] = []
    for unit, size in (("d", 86_400_000), ("h", 3_600_000), ("m", 60_000)):
        count, total = divmod(total, size)
        if count:
            parts.append(f"{count}{unit}")
    if total:
        seconds = f"{total / 1000:.3f}".rstrip("0").rstrip(".")
        parts.append(f"{seconds}s")
    return "".join(parts)
