"""PURE: 5-field crontab expressions: their check, and their fire times on the wall clock.

An expression means what APScheduler 3.11's ``CronTrigger`` makes of it evaluated in
UTC on naive wall-clock times, which is what :mod:`scheduler.tour.calendar` has always
fed it (it then turns each wall time into an instant by its own gap and repeat rules):
every field must match, day of month *and* day of week (not Vixie cron's either), at
second 0. Day-of-week numbers are crontab's (0 or 7 = Sunday, ranges may wrap), turned
into APScheduler's names by :func:`crontab_weekdays`.

The usual crontab (numbers, ``*``, ranges, steps and lists of them) is worked out here:
each field becomes a set, and the fire times a walk over the days. Asking the trigger
for one fire at a time cost 0.12 ms a fire, 0.05 s of checking an hourly job over the
14-day horizon (cProfile), and importing it pulls in asyncio and ssl (0.08 s of a
command's start). Anything else APScheduler accepts (month names, ``last``) is left to
its trigger, imported then, and so is every expression this module does not accept,
so that an error reads as it always has. The tests compare both ways of reading on
random expressions.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, date, datetime, timedelta
from functools import lru_cache
from typing import Any

__all__ = [
    "CRON_DAYS",
    "CronFields",
    "check_cron",
    "cron_fields",
    "cron_walls",
    "crontab_weekdays",
]

_FIELDS = ("minute", "hour", "day", "month", "day_of_week")
#: Day-of-week names, crontab numbering (0 = Sunday).
CRON_DAYS = ("sun", "mon", "tue", "wed", "thu", "fri", "sat")
# APScheduler 3's own numbering: 0 = Monday, as date.weekday().
_APS_DAYS = ("mon", "tue", "wed", "thu", "fri", "sat", "sun")
# The ranges APScheduler checks each field against (its MIN_VALUES / MAX_VALUES).
_LIMITS = {"minute": (0, 59), "hour": (0, 23), "day": (1, 31), "month": (1, 12)}
# One part of a list: APScheduler's AllExpression and RangeExpression, no more.
_PART = re.compile(r"(\*|(\d+)(?:-(\d+))?)(?:/(\d+))?")
_SEPARATOR = re.compile(" *, *")
_ONE_DAY = timedelta(days=1)
_ONE_US = timedelta(microseconds=1)
# The Gregorian calendar repeats its weekdays every 400 years: an expression that does
# not fire in 400 years from some date never does.
_CYCLE_YEARS = 400


@dataclass(frozen=True, slots=True)
class CronFields:
    """An expression as sets: minutes, hours, days of the month, months, and weekdays
    (0 = Monday, as ``date.weekday()``)."""

    minutes: tuple[int, ...]
    hours: tuple[int, ...]
    days: frozenset[int]
    months: frozenset[int]
    weekdays: frozenset[int]

    def on(self, day: date) -> bool:
        """Whether the expression fires on ``day`` (at some minute)."""
        return day.month in self.months and day.day in self.days and day.weekday() in self.weekdays

    def walls(self, first: datetime, last: datetime) -> Iterator[datetime]:
        """Naive wall-clock fire times in ``[first, last]``, in order."""
        day = first.date()
        while day <= last.date():
            if self.on(day):
                midnight = datetime(day.year, day.month, day.day)
                for hour in self.hours:
                    for minute in self.minutes:
                        wall = midnight.replace(hour=hour, minute=minute)
                        if first <= wall <= last:
                            yield wall
            day += _ONE_DAY

    def fires(self, since: date) -> bool:
        """Whether it ever fires on or after ``since``."""
        year, month = since.year, since.month
        for _ in range(_CYCLE_YEARS * 12):
            if month in self.months:
                length = _month_length(year, month)
                for number in self.days:
                    if number <= length and date(year, month, number).weekday() in self.weekdays:
                        return True
            year, month = (year + 1, 1) if month == 12 else (year, month + 1)
        return False


def _month_length(year: int, month: int) -> int:
    following = date(year + 1, 1, 1) if month == 12 else date(year, month + 1, 1)
    return (following - date(year, month, 1)).days


def crontab_weekdays(text: str) -> str:
    """Crontab day-of-week (0/7 = Sunday, ranges may wrap) -> APScheduler 3 names."""
    out: list[str] = []
    for part in text.lower().split(","):
        body, _, step_text = part.partition("/")
        step = int(step_text) if step_text.isdigit() else None
        if step_text and step is None:
            raise ValueError(f"day-of-week step {step_text!r} is not a number")
        if step == 0:
            raise ValueError("day-of-week step must be 1 or more")
        if body == "*":
            first, last = 0, 6
        elif "-" in body:
            lo, _, hi = body.partition("-")
            first, last = _crontab_day(lo), _crontab_day(hi)
            if last < first:
                last += 7
        else:
            if step is not None:
                raise ValueError(f"day-of-week {part!r}: a step needs a range or *")
            first = last = _crontab_day(body)
        out.extend(CRON_DAYS[d % 7] for d in range(first, last + 1, step or 1))
    return ",".join(dict.fromkeys(out))


def _crontab_day(word: str) -> int:
    if word.isdigit() and 0 <= int(word) <= 7:
        return int(word) % 7
    if word[:3] in CRON_DAYS and len(word) == 3:
        return CRON_DAYS.index(word)
    raise ValueError(f"day-of-week {word!r}: use 0-7 (0 and 7 are Sunday) or sun, mon, ... sat")


def _values(text: str, name: str) -> frozenset[int] | None:
    """The values one field allows, as APScheduler reads it; None for what this module
    leaves to APScheduler (anything but numbers, ``*``, ranges and steps; anything it
    would refuse)."""
    lo, hi = _LIMITS[name]
    out: set[int] = set()
    for part in _SEPARATOR.split(text.strip()):
        match = _PART.fullmatch(part)
        if match is None:
            return None
        whole, first_text, last_text, step_text = match.groups()
        step = int(step_text) if step_text is not None else None
        if step == 0:
            return None
        if whole == "*":
            if step and step > hi - lo:
                return None
            first, last = lo, hi
        else:
            first = int(first_text)
            last_or_none = int(last_text) if last_text is not None else None
            if last_or_none is None and step is None:
                last_or_none = first
            # APScheduler's own checks, its own arithmetic (``last or max``) included.
            if last_or_none is not None and first > last_or_none:
                return None
            if first < lo or (last_or_none is not None and last_or_none > hi):
                return None
            if step and step > (last_or_none or hi) - first:
                return None
            last = hi if last_or_none is None else last_or_none
        out.update(range(first, last + 1, step or 1))
    return frozenset(out)


@lru_cache(maxsize=256)
def cron_fields(expr: str) -> CronFields | None:
    """``expr`` (five fields, single spaces) as sets, or None if it is one this module
    leaves to APScheduler (see the module docstring)."""
    *texts, day_of_week = expr.split()
    try:
        names = crontab_weekdays(day_of_week)
    except ValueError:
        return None
    minutes, hours, days, months = (
        _values(text, name) for text, name in zip(texts, _FIELDS[:4], strict=True)
    )
    if minutes is None or hours is None or days is None or months is None:
        return None
    weekdays = frozenset(_APS_DAYS.index(n) for n in names.split(","))
    return CronFields(tuple(sorted(minutes)), tuple(sorted(hours)), days, months, weekdays)


def check_cron(expr: str) -> str:
    """Validate a 5-field crontab expression; return it with single spaces.

    Raises ValueError naming the field and saying what is allowed, or saying the
    expression never fires (``0 0 30 2 *``).
    """
    fields = expr.split()
    if len(fields) != 5:
        raise ValueError(
            f"cron {expr!r} has {len(fields)} field(s); write 5: "
            "minute hour day-of-month month day-of-week, e.g. '0 3 * * *'"
        )
    text = " ".join(fields)
    sets = cron_fields(text)
    if sets is not None:
        fires = sets.fires(date(2000, 1, 1))
    else:
        try:
            trigger = _trigger(text)
        except ValueError as err:
            raise ValueError(str(err)) from None
        fires = trigger.get_next_fire_time(None, datetime(2000, 1, 1, tzinfo=UTC)) is not None
    if not fires:
        raise ValueError(f"cron {expr!r} never fires (no such date)")
    return text


def cron_walls(expr: str, first: datetime, last: datetime) -> Iterator[datetime]:
    """Naive wall-clock fire times of ``expr`` (checked) in ``[first, last]``, in order."""
    sets = cron_fields(expr)
    if sets is not None:
        yield from sets.walls(first, last)
        return
    yield from trigger_walls(expr, first, last)


def trigger_walls(expr: str, first: datetime, last: datetime) -> Iterator[datetime]:
    """The same fire times as APScheduler's trigger gives them, one at a time."""
    trigger = _trigger(expr)
    now = first.replace(tzinfo=UTC)
    stop = last.replace(tzinfo=UTC)
    previous: datetime | None = None
    while True:
        fire = trigger.get_next_fire_time(previous, now)
        if fire is None or fire > stop:
            return
        yield fire.replace(tzinfo=None)
        previous, now = fire, fire + _ONE_US


@lru_cache(maxsize=256)
def _trigger(expr: str) -> Any:
    """APScheduler's trigger in UTC, to be fed wall-clock times; ValueError naming the
    field it refuses."""
    # Imported here: most expressions never need it (see the module docstring).
    from apscheduler.triggers.cron import CronTrigger

    kwargs: dict[str, str] = {}
    for name, value in zip(_FIELDS, expr.split(), strict=True):
        try:
            kwargs[name] = crontab_weekdays(value) if name == "day_of_week" else value
            CronTrigger(timezone=UTC, **{name: kwargs[name]})
        except ValueError as err:
            label = name.replace("_", "-")
            if name == "day":
                label = "day-of-month"
            raise ValueError(f"cron {expr!r}: {label} field {value!r}: {err}") from None
    return CronTrigger(timezone=UTC, **kwargs)
