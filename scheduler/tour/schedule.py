"""When tours run and jobs fire: the schedule and place models (validation only).

A schedule is one of two kinds:

- a **window** schedule (``window`` and no trigger): a tour runs from the start to the
  end of each window;
- a **trigger** schedule (exactly one of ``cron``, ``every``, ``at``): a job fires at
  instants, and its length is its own. A ``window`` beside a trigger only lets the
  trigger fire inside the window.

``days``, ``dates`` and ``except`` pick local dates: the window's start date when there
is a window, else the trigger's own date. Everything is in the site's time zone. What
users write (YAML)::

    schedule: {window: {from: "22:00", to: "06:00"}, days: [mon, tue, wed, thu, fri]}
    schedule: {window: {from: dusk+15m, to: dawn}}
    schedule: {cron: "0 3 * * *", except: [2026-12-25]}
    schedule: {every: 1h, window: {from: "07:00", to: "19:00"}}
    schedule: {every: 15m, anchor: "00:05"}
    schedule: {at: ["06:30", sunset-5m], dates: {from: 2026-04-01, to: 2026-09-30}}
    schedule: {at: dusk, days: mon-fri}

Times of day are ``HH:MM`` or ``HH:MM:SS`` (00:00-23:59:59), or a sun event
(``sunrise``, ``sunset``, ``dawn``, ``dusk``; dawn and dusk are civil twilight, the sun
6 degrees below the horizon) with an optional offset such as ``dusk+15m``. Durations
(``every``, sun offsets) are written in the one grammar of :mod:`scheduler.tour.duration`,
as step durations are: ``90s``, ``1.5s``, ``15m``, ``1h30m``. The occurrence math lives
in :mod:`scheduler.tour.calendar`; this module only parses and validates.
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass
from datetime import date, time, timedelta
from enum import StrEnum
from functools import lru_cache
from typing import Annotated, Any, Literal
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError, available_timezones

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainSerializer,
    ValidationInfo,
    WithJsonSchema,
    field_validator,
    model_validator,
)

from scheduler.tour.duration import format_duration, parse_duration

__all__ = [
    "DateRange",
    "DayTime",
    "Place",
    "Schedule",
    "SunEvent",
    "Weekday",
    "Window",
    "format_duration",
    "parse_day_time",
    "parse_duration",
]

_TIME_HELP = (
    "write a time of day as HH:MM (00:00-23:59) or a sun event "
    "(sunrise, sunset, dawn, dusk) with an optional offset such as dusk+15m"
)
# Sun offsets beyond this would move an event onto another day, which no one means.
MAX_SUN_OFFSET = timedelta(hours=6)
MIN_EVERY = timedelta(seconds=1)
MAX_EVERY = timedelta(hours=24)


class SunEvent(StrEnum):
    """Sun events astral computes; dawn and dusk are civil twilight (6 degrees)."""

    SUNRISE = "sunrise"
    SUNSET = "sunset"
    DAWN = "dawn"
    DUSK = "dusk"


_WEEKDAY_ORDER = ("mon", "tue", "wed", "thu", "fri", "sat", "sun")


class Weekday(StrEnum):
    """Days of the week, Monday first (``Weekday.MON.number == 0``, as ``date.weekday()``)."""

    MON = "mon"
    TUE = "tue"
    WED = "wed"
    THU = "thu"
    FRI = "fri"
    SAT = "sat"
    SUN = "sun"

    @property
    def number(self) -> int:
        """0 for Monday ... 6 for Sunday, as ``date.weekday()`` counts."""
        return _WEEKDAY_ORDER.index(self.value)


_WEEKDAY_NAMES: dict[str, Weekday] = {
    **{d.value: d for d in Weekday},
    **dict(
        zip(
            ("monday", "tuesday", "wednesday", "thursday", "friday", "saturday", "sunday"),
            Weekday,
            strict=True,
        )
    ),
}


# --- durations --------------------------------------------------------------------


def _every(value: object) -> timedelta:
    return parse_duration(value, least=MIN_EVERY, most=MAX_EVERY)


# --- times of day -----------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class DayTime:
    """A time of day: a clock time, or a sun event plus a signed offset.

    Exactly one of ``clock`` and ``sun`` is set; ``offset`` is zero for clock times.
    ``str()`` gives the text users write (``"22:00"``, ``"dusk+15m"``).
    """

    clock: time | None = None
    sun: SunEvent | None = None
    offset: timedelta = timedelta(0)

    def __str__(self) -> str:
        if self.clock is not None:
            spec = "%H:%M:%S" if self.clock.second else "%H:%M"
            return self.clock.strftime(spec)
        assert self.sun is not None
        if not self.offset:
            return self.sun.value
        sign = "-" if self.offset < timedelta(0) else "+"
        return f"{self.sun.value}{sign}{format_duration(abs(self.offset))}"


_CLOCK_RE = re.compile(r"(\d{1,2}):(\d{2})(?::(\d{2}))?")
_SUN_RE = re.compile(r"([a-z]+)\s*(?:([+-])\s*(.+))?")


def _suggest(word: str, choices: list[str]) -> str:
    close = difflib.get_close_matches(word, choices, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def parse_day_time(value: object) -> DayTime:
    """Parse ``"22:00"``, ``"06:30:15"``, ``"dusk"``, ``"dusk+15m"``, ``"dawn - 1h"``."""
    if isinstance(value, DayTime):
        return value
    if isinstance(value, time):
        return DayTime(clock=value.replace(tzinfo=None, microsecond=0))
    if isinstance(value, bool) or not isinstance(value, str):
        raise ValueError(f"{value!r} is not a time of day; {_TIME_HELP}")
    text = value.strip().lower()
    clock = _CLOCK_RE.fullmatch(text)
    if clock:
        hour, minute, second = (int(g or 0) for g in clock.groups())
        if hour == 24 and minute == 0 and second == 0:
            raise ValueError(f"{value!r} is not a time of day; write 00:00 for midnight")
        if hour > 23 or minute > 59 or second > 59:
            raise ValueError(
                f"{value!r} is out of range: hours are 00-23, minutes and seconds 00-59"
            )
        return DayTime(clock=time(hour, minute, second))
    sun = _SUN_RE.fullmatch(text)
    if sun is None:
        raise ValueError(f"{value!r} is not a time of day; {_TIME_HELP}")
    name, sign, offset_text = sun.groups()
    if name not in SunEvent.__members__.values():
        hint = _suggest(name, [e.value for e in SunEvent])
        raise ValueError(f"unknown sun event {name!r}{hint}; {_TIME_HELP}")
    offset = timedelta(0)
    if sign:
        offset = parse_duration(offset_text, f"in {value!r}, the offset", most=MAX_SUN_OFFSET)
        offset = -offset if sign == "-" else offset
    return DayTime(sun=SunEvent(name), offset=offset)


def _parse_clock_only(value: object) -> DayTime:
    parsed = parse_day_time(value)
    if parsed.sun is not None:
        raise ValueError(f"{value!r}: anchor must be a clock time HH:MM, not a sun event")
    return parsed


def _parse_weekdays(value: object) -> Any:
    """``[mon, fri]``, ``"mon-fri"``, ``"sat,sun"`` -> a sorted tuple of weekday names."""
    items: list[object]
    if isinstance(value, str):
        items = [p for p in re.split(r"[,\s]+", value.strip()) if p]
    elif isinstance(value, list | tuple | set | frozenset):
        items = list(value)
    else:
        return value  # let pydantic say what type it wanted
    out: set[Weekday] = set()
    names = list(Weekday)
    for item in items:
        if isinstance(item, Weekday):
            out.add(item)
            continue
        if not isinstance(item, str):
            raise ValueError(f"{item!r} is not a weekday; use mon, tue, wed, thu, fri, sat, sun")
        word = item.strip().lower()
        if "-" in word:
            lo, _, hi = word.partition("-")
            first, last = _weekday(lo), _weekday(hi)
            span = (last.number - first.number) % 7
            out.update(names[(first.number + k) % 7] for k in range(span + 1))
        else:
            out.add(_weekday(word))
    if not out:
        raise ValueError("days is empty; list at least one of mon, tue, wed, thu, fri, sat, sun")
    return tuple(sorted(out, key=lambda d: d.number))


def _weekday(word: str) -> Weekday:
    try:
        return _WEEKDAY_NAMES[word.strip().lower()]
    except KeyError:
        hint = _suggest(word.strip().lower(), list(_WEEKDAY_NAMES))
        raise ValueError(
            f"unknown weekday {word!r}{hint}; use mon, tue, wed, thu, fri, sat, sun"
        ) from None


_TimeOfDay = Annotated[
    DayTime,
    BeforeValidator(parse_day_time),
    PlainSerializer(str, return_type=str),
    WithJsonSchema({"type": "string", "examples": ["22:00", "dusk+15m", "dawn-10m"]}),
]
_ClockTime = Annotated[
    DayTime,
    BeforeValidator(_parse_clock_only),
    PlainSerializer(str, return_type=str),
    WithJsonSchema({"type": "string", "examples": ["00:00", "07:30"]}),
]
_Every = Annotated[
    timedelta,
    BeforeValidator(_every),
    PlainSerializer(format_duration, return_type=str),
    WithJsonSchema({"type": "string", "examples": ["90s", "15m", "1h"]}),
]
_Weekdays = Annotated[tuple[Weekday, ...], BeforeValidator(_parse_weekdays)]


def _one_or_many(value: object) -> object:
    return [value] if isinstance(value, str | time | DayTime) else value


_FROZEN = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)


# --- the models -------------------------------------------------------------------


class Window(BaseModel):
    """A daily window ``from`` -> ``to`` in local time; it may cross midnight.

    The window that starts on local date D starts at ``from`` on D and ends at the first
    ``to`` after that start (on D or D+1), so ``22:00 -> 06:00`` ends the next morning.
    A whole day is written ``00:00 -> 00:00``, midnight to midnight; any other window
    whose ends are the same is refused, since ``18:00 -> 18:00`` reads as no time at all
    as readily as a day.
    """

    model_config = _FROZEN

    start: _TimeOfDay = Field(alias="from", description="when the window opens")
    end: _TimeOfDay = Field(alias="to", description="when the window closes")

    @field_validator("end")
    @classmethod
    def _not_empty(cls, value: DayTime, info: ValidationInfo) -> DayTime:
        if value == info.data.get("start") and value != _MIDNIGHT:
            raise ValueError(
                f"from and to are both {value}: a window must end after it starts; "
                "for a whole day write window: {from: '00:00', to: '00:00'}"
            )
        return value


_MIDNIGHT = DayTime(clock=time(0, 0))


# Dates a schedule may name. The calendar looks days either side of each one and up to
# two years ahead; Python's dates end at 9999-12-31.
FIRST_YEAR, LAST_YEAR = 1900, 9990


def _in_reach(value: date, hint: str = "") -> date:
    if not FIRST_YEAR <= value.year <= LAST_YEAR:
        raise ValueError(f"date {value} is outside the years {FIRST_YEAR}-{LAST_YEAR}{hint}")
    return value


def _range_end(value: date) -> date:
    return _in_reach(value, "; leave it out for a range open at that end")


_Date = Annotated[date, AfterValidator(_in_reach)]
_RangeEnd = Annotated[date, AfterValidator(_range_end)]


class DateRange(BaseModel):
    """Local dates, both ends included; either end may be left open."""

    model_config = _FROZEN

    first: _RangeEnd | None = Field(default=None, alias="from")
    last: _RangeEnd | None = Field(default=None, alias="to")

    @model_validator(mode="after")
    def _ordered(self) -> DateRange:
        if self.first and self.last and self.first > self.last:
            raise ValueError(f"dates: from {self.first} is after to {self.last}")
        return self

    def __contains__(self, day: object) -> bool:
        if not isinstance(day, date):
            return False
        return (self.first is None or day >= self.first) and (self.last is None or day <= self.last)


class Schedule(BaseModel):
    """When a tour runs (window schedule) or a job fires (trigger schedule).

    Fields (YAML keys): ``window`` {from, to}; one trigger of ``cron`` (5 fields, minute
    hour day-of-month month day-of-week, 0 or 7 = Sunday as in crontab), ``every`` (a
    duration up to 24h, counted from ``anchor``, default 00:00, each local day, or from
    each window's start) or ``at`` (one or more times of day); and the date filters
    ``days``, ``dates`` and ``except``.
    """

    model_config = _FROZEN

    window: Window | None = None
    cron: str | None = Field(default=None, examples=["0 3 * * *", "*/15 * * * mon-fri"])
    every: _Every | None = None
    anchor: _ClockTime | None = None
    at: Annotated[tuple[_TimeOfDay, ...], BeforeValidator(_one_or_many)] | None = None
    days: _Weekdays | None = None
    dates: DateRange | None = None
    exclude: Annotated[tuple[_Date, ...], BeforeValidator(_one_or_many)] = Field(
        default=(), alias="except"
    )

    @field_validator("cron")
    @classmethod
    def _valid_cron(cls, value: str | None) -> str | None:
        if value is None:
            return None
        from scheduler.tour.calendar import check_cron

        return check_cron(value)

    @field_validator("at")
    @classmethod
    def _valid_at(cls, value: tuple[DayTime, ...] | None) -> tuple[DayTime, ...] | None:
        if value is not None and not value:
            raise ValueError("at is empty; give one or more times such as '06:30' or dusk")
        return value

    @model_validator(mode="after")
    def _one_kind(self) -> Schedule:
        triggers = [name for name in ("cron", "every", "at") if getattr(self, name) is not None]
        if len(triggers) > 1:
            raise ValueError(
                f"give one trigger, not {' and '.join(triggers)}: "
                "cron, every or at (a window beside it limits when it fires)"
            )
        if not triggers and self.window is None:
            raise ValueError(
                "a schedule needs a window (window: {from: '22:00', to: '06:00'}) "
                "or one trigger: cron, every or at"
            )
        if self.anchor is not None and self.every is None:
            raise ValueError("anchor only applies to every (e.g. every: 15m, anchor: '00:05')")
        return self

    @property
    def kind(self) -> Literal["window", "trigger"]:
        """``"window"``: occurrences have an end; ``"trigger"``: they are instants."""
        has_trigger = self.cron is not None or self.every is not None or self.at is not None
        return "trigger" if has_trigger else "window"

    def describe(self) -> str:
        """One short line saying what the schedule is, in the words users write."""
        parts: list[str] = []
        if self.cron is not None:
            parts.append(f"cron {self.cron!r}")
        if self.every is not None:
            parts.append(f"every {format_duration(self.every)}")
            if self.anchor is not None:
                parts.append(f"from {self.anchor}")
        if self.at is not None:
            parts.append("at " + ", ".join(str(t) for t in self.at))
        if self.window is not None:
            word = "inside" if parts else "window"
            parts.append(f"{word} {self.window.start}-{self.window.end}")
        if self.days is not None:
            parts.append("on " + ",".join(d.value for d in self.days))
        if self.dates is not None:
            parts.append(f"dates {self.dates.first or '...'}..{self.dates.last or '...'}")
        if self.exclude:
            parts.append("except " + ",".join(d.isoformat() for d in self.exclude))
        return " ".join(parts)


@lru_cache(maxsize=1)
def _zone_names() -> list[str]:
    return sorted(available_timezones())


class Place(BaseModel):
    """Where a site is: its IANA time zone and its position, for sun times.

    ``elevation`` (metres above the horizon around it) moves sunrise earlier and sunset
    later a little; leave it out at ground level.
    """

    model_config = _FROZEN

    timezone: str = Field(examples=["Europe/London"])
    latitude: float = Field(ge=-90, le=90, description="degrees north, -90 to 90")
    longitude: float = Field(ge=-180, le=180, description="degrees east, -180 to 180")
    elevation: float | None = Field(default=None, ge=0, le=9000, description="metres")

    @field_validator("timezone")
    @classmethod
    def _valid_zone(cls, value: str) -> str:
        try:
            ZoneInfo(value)
        except (ZoneInfoNotFoundError, ValueError):
            hint = _suggest(value, _zone_names())
            raise ValueError(
                f"unknown time zone {value!r}{hint}; use an IANA name such as Europe/London"
            ) from None
        return value

    @property
    def zone(self) -> ZoneInfo:
        return ZoneInfo(self.timezone)
