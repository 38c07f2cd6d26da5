"""The value types of tour files: durations, presets, addresses, speeds, aux outputs, names.

Each type is an ``Annotated`` pydantic type whose validator gives one clear message
naming the range (``must be 1-96, got 97``), so a file's errors read the same whatever
field they are in. Ranges come from :mod:`scheduler.protocol`, never from here.

Durations are written in the one grammar of :mod:`scheduler.tour.duration`, as on the
command line and in the control API::

    10s   2m   1h30m   1.5s   250ms   1d

A bare number is refused (is ``10`` seconds or minutes?), and so is a minus sign: no
length in a file counts backwards.
"""

from __future__ import annotations

import difflib
import re
from datetime import date, timedelta
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, PlainSerializer, WithJsonSchema
from pydantic_core import PydanticCustomError

from scheduler.errors import DurationError
from scheduler.protocol import ADDRESS_MAX, ADDRESS_MIN, Focus, Iris, Pan, Tilt, Zoom
from scheduler.protocol.commands import (
    AUX_MAX,
    AUX_MIN,
    PAN_SPEED_MAX,
    PRESET_MAX,
    PRESET_MIN,
    SPECIAL_PRESETS,
    TILT_SPEED_MAX,
    ZOOM_SPEED_MAX,
)
from scheduler.tour import duration as grammar
from scheduler.tour.duration import format_duration, is_negative, ms

__all__ = [
    "DIRECTIONS",
    "AddressField",
    "AuxNumber",
    "AuxRef",
    "CameraSet",
    "Directions",
    "Duration",
    "EndPosition",
    "Name",
    "PanSpeed",
    "PatrolNumber",
    "PositiveDuration",
    "Preset",
    "PresetRef",
    "Priority",
    "RepeatField",
    "Speed",
    "TiltSpeed",
    "ZoomSpeed",
    "bbv_error",
    "format_duration",
    "ms",
    "parse_duration",
    "shown",
    "suggest",
]

MAX_DURATION = timedelta(days=7)
PRIORITY_MAX = 99

_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def bbv_error(message: str) -> PydanticCustomError:
    """A pydantic error whose message is exactly ``message`` (no 'Value error,' prefix)."""
    # Through the context, so braces in the text are not read as template fields.
    return PydanticCustomError("bbv", "{message}", {"message": message})


def suggest(word: str, choices: list[str] | tuple[str, ...], *, cutoff: float = 0.6) -> str:
    """``"; did you mean 'x'?"`` for the nearest of ``choices``, or an empty string.

    ``cutoff`` is difflib's similarity ratio a choice needs (0-1).
    """
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=cutoff)
    return f"; did you mean {close[0]!r}?" if close else ""


def shown(value: object) -> str:
    """``value`` as it is written in YAML where Python would differ: true, null,
    2026-12-25, [a, b], {k: v}; text and numbers as Python quotes them."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, date):
        return value.isoformat()
    if isinstance(value, list | tuple):
        return f"[{', '.join(map(shown, value))}]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{key}: {shown(item)}" for key, item in value.items()) + "}"
    return repr(value)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


# --- durations --------------------------------------------------------------------


def parse_duration(
    value: object, what: str = "duration", *, most: timedelta | None = MAX_DURATION
) -> timedelta:
    """The one grammar (:mod:`scheduler.tour.duration`) as a pydantic error, at most ``most``.

    Values in files are at most 7 days: no step or limit is longer.
    """
    try:
        return grammar.parse_duration(value, what, most=most)
    except DurationError as err:
        raise bbv_error(str(err)) from None


def _positive_duration(value: object) -> timedelta:
    try:
        return grammar.parse_duration(value, positive=True, most=MAX_DURATION)
    except DurationError as err:
        raise bbv_error(str(err)) from None


_DURATION_SCHEMA = WithJsonSchema({"type": "string", "examples": ["10s", "2m", "1h30m"]})
Duration = Annotated[
    timedelta,
    BeforeValidator(parse_duration),
    PlainSerializer(format_duration, return_type=str),
    _DURATION_SCHEMA,
]
PositiveDuration = Annotated[
    timedelta,
    BeforeValidator(_positive_duration),
    PlainSerializer(format_duration, return_type=str),
    _DURATION_SCHEMA,
]


# --- integers with ranges -----------------------------------------------------------


def _number(value: object, what: str) -> int:
    """An int, or a decimal / 0x-hex string of one (speeds are often written in hex)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    if isinstance(value, str):
        try:
            return int(value.strip(), 0)
        except ValueError:
            pass
    raise bbv_error(f"{what} must be a whole number, got {shown(value)}")


def _ranged(what: str, lo: int, hi: int, *, hex_: bool = False) -> Any:
    def check(value: object) -> int:
        number = _number(value, what) if hex_ else value
        if not _is_int(number):
            raise bbv_error(f"{what} must be a whole number {lo}-{hi}, got {shown(value)}")
        assert isinstance(number, int)
        if not lo <= number <= hi:
            if hex_:
                raise bbv_error(
                    f"{what} must be 0x{lo:02X}-0x{hi:02X} ({lo}-{hi}), "
                    f"got 0x{number:02X} ({number})"
                )
            raise bbv_error(f"{what} must be {lo}-{hi}, got {number}")
        return number

    return BeforeValidator(check)


def _preset(value: object) -> int:
    if not isinstance(value, int) or isinstance(value, bool):
        raise bbv_error(f"preset must be a number {PRESET_MIN}-{PRESET_MAX}, got {shown(value)}")
    if value in SPECIAL_PRESETS:
        raise bbv_error(f"preset {value} is special: use {SPECIAL_PRESETS[value]}")
    if not PRESET_MIN <= value <= PRESET_MAX:
        raise bbv_error(f"preset must be {PRESET_MIN}-{PRESET_MAX}, got {value}")
    return value


AddressField = Annotated[int, _ranged("address", ADDRESS_MIN, ADDRESS_MAX)]
Preset = Annotated[int, BeforeValidator(_preset)]
PanSpeed = Annotated[int, _ranged("pan speed", 0, PAN_SPEED_MAX, hex_=True)]
TiltSpeed = Annotated[int, _ranged("tilt speed", 0, TILT_SPEED_MAX, hex_=True)]
# One number for both axes must suit the narrower one (tilt tops out at 0x3F).
Speed = Annotated[int, _ranged("speed (pan and tilt)", 0, TILT_SPEED_MAX, hex_=True)]
ZoomSpeed = Annotated[int, _ranged("zoom lens speed", 0, ZOOM_SPEED_MAX)]
AuxNumber = Annotated[int, _ranged("aux", AUX_MIN, AUX_MAX)]
Priority = Annotated[int, _ranged("priority", 0, PRIORITY_MAX)]
PatrolNumber = Annotated[int, _ranged("patrol", 1, 2)]


# --- names and references -----------------------------------------------------------


def _name(value: object) -> str:
    if not isinstance(value, str) or not _NAME_RE.fullmatch(value):
        raise bbv_error(
            f"name {value!r} must be 1-64 letters, digits, '-', '_' or '.', "
            "starting with a letter or digit"
        )
    return value


Name = Annotated[str, BeforeValidator(_name)]

PRESET_NAMES = ("home", "wash")


def _preset_ref(value: object) -> int | str:
    if isinstance(value, str):
        word = value.strip().lower()
        if word in PRESET_NAMES:
            return word
        raise bbv_error(
            f"{value!r} is not a preset; use 1-32, home or wash{suggest(word, PRESET_NAMES)}"
        )
    return _preset(value)


PresetRef = Annotated[int | str, BeforeValidator(_preset_ref)]

END_WORDS = ("home", "stay", "return")


def _end_position(value: object) -> int | str:
    if isinstance(value, str):
        word = value.strip().lower()
        if word in END_WORDS:
            return word
        raise bbv_error(
            f"end {value!r} must be home, stay, return or a preset 1-32{suggest(word, END_WORDS)}"
        )
    return _preset(value)


EndPosition = Annotated[int | str, BeforeValidator(_end_position)]


def _aux_ref(value: object) -> int | str:
    if isinstance(value, str):
        return _name(value.strip().lower())
    if not _is_int(value) or not AUX_MIN <= value <= AUX_MAX:  # type: ignore[operator]
        raise bbv_error(f"aux must be {AUX_MIN}-{AUX_MAX} or an output name, got {shown(value)}")
    return value  # type: ignore[return-value]


AuxRef = Annotated[int | str, BeforeValidator(_aux_ref)]


def _camera_set(value: object) -> Any:
    if value == "all":
        return "all"
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list | tuple) or not items:
        raise bbv_error(
            f"cameras must be a camera name, a list of names or all, got {shown(value)}"
        )
    names = tuple(_name(item) for item in items)
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise bbv_error(f"camera {name!r} is listed twice")
        seen.add(name)
    return names


CameraSet = Annotated[Literal["all"] | tuple[str, ...], BeforeValidator(_camera_set)]


# --- repeat -------------------------------------------------------------------------


def _repeat(value: object) -> int | str | timedelta:
    if isinstance(value, str) and value.strip().lower() in ("forever", "once"):
        return "forever" if value.strip().lower() == "forever" else 1
    if _is_int(value):
        if value < 1:  # type: ignore[operator]
            raise bbv_error(f"repeat must be at least 1 round, got {value}")
        return value  # type: ignore[return-value]
    if isinstance(value, str | timedelta):
        try:
            return _positive_duration(value)
        except PydanticCustomError:
            if isinstance(value, timedelta) or is_negative(value):
                raise bbv_error(f"repeat {shown(value)} must not be negative") from None
    raise bbv_error(
        f"repeat {value!r} must be forever, once, a number of rounds (3) or a duration (2h)"
    )


def _repeat_out(value: int | str | timedelta) -> int | str:
    return format_duration(value) if isinstance(value, timedelta) else value


RepeatField = Annotated[
    Literal["forever"] | int | timedelta,
    BeforeValidator(_repeat),
    PlainSerializer(_repeat_out),
]


# --- movement directions ------------------------------------------------------------

DIRECTIONS: dict[str, Pan | Tilt | Zoom | Focus | Iris] = {
    "left": Pan.LEFT,
    "right": Pan.RIGHT,
    "up": Tilt.UP,
    "down": Tilt.DOWN,
    "in": Zoom.IN,
    "out": Zoom.OUT,
    "near": Focus.NEAR,
    "far": Focus.FAR,
    "open": Iris.OPEN,
    "close": Iris.CLOSE,
}
_AXIS_ORDER = (Pan, Tilt, Zoom, Focus, Iris)


def _directions(value: object) -> tuple[str, ...]:
    words: list[object]
    if isinstance(value, str):
        words = list(value.replace(",", " ").split())
    elif isinstance(value, list | tuple):
        words = list(value)
    else:
        words = []
    if not words:
        raise bbv_error(f"move needs a direction: {' '.join(DIRECTIONS)}")
    by_axis: dict[type, str] = {}
    for word in words:
        if not isinstance(word, str) or word.lower() not in DIRECTIONS:
            tip = suggest(str(word).lower(), list(DIRECTIONS))
            raise bbv_error(f"unknown direction {word!r}{tip or '; use ' + ' '.join(DIRECTIONS)}")
        axis = type(DIRECTIONS[word.lower()])
        if axis in by_axis and by_axis[axis] != word.lower():
            raise bbv_error(f"{by_axis[axis]} and {word.lower()} cannot be combined")
        by_axis[axis] = word.lower()
    return tuple(by_axis[axis] for axis in _AXIS_ORDER if axis in by_axis)


Directions = Annotated[
    tuple[str, ...],
    BeforeValidator(_directions),
    PlainSerializer(" ".join, return_type=str),
]
