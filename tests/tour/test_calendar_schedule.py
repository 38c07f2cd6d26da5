"""The schedule and place models: what users may write, and what they are told."""

from __future__ import annotations

from datetime import date, time, timedelta
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from scheduler.tour.schedule import (
    DayTime,
    Place,
    Schedule,
    SunEvent,
    Weekday,
    format_duration,
    parse_day_time,
    parse_duration,
)

# (what the user wrote, the parsed value, why the row is here)
DAY_TIMES = [
    ("22:00", DayTime(clock=time(22, 0)), "plain HH:MM"),
    ("6:30", DayTime(clock=time(6, 30)), "one-digit hour"),
    ("06:30:15", DayTime(clock=time(6, 30, 15)), "seconds"),
    ("00:00", DayTime(clock=time(0)), "midnight"),
    ("dusk", DayTime(sun=SunEvent.DUSK), "bare sun event"),
    ("dusk+15m", DayTime(sun=SunEvent.DUSK, offset=timedelta(minutes=15)), "positive offset"),
    ("dawn-10m", DayTime(sun=SunEvent.DAWN, offset=timedelta(minutes=-10)), "negative offset"),
    ("Sunset - 1h30m", DayTime(sun=SunEvent.SUNSET, offset=-timedelta(minutes=90)), "spaces, case"),
    ("sunrise+90s", DayTime(sun=SunEvent.SUNRISE, offset=timedelta(seconds=90)), "seconds offset"),
]


@pytest.mark.parametrize(("text", "expected", "reason"), DAY_TIMES)
def test_day_time_parses(text: str, expected: DayTime, reason: str) -> None:
    assert parse_day_time(text) == expected, reason


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (DayTime(clock=time(22, 0)), "22:00"),
        (DayTime(clock=time(6, 30, 15)), "06:30:15"),
        (DayTime(sun=SunEvent.DUSK, offset=timedelta(minutes=15)), "dusk+15m"),
        (DayTime(sun=SunEvent.DAWN, offset=-timedelta(minutes=90)), "dawn-1h30m"),
        (DayTime(sun=SunEvent.SUNSET), "sunset"),
    ],
)
def test_day_time_prints_what_users_write(value: DayTime, text: str) -> None:
    assert str(value) == text


# (text, a fragment the message must hold, why)
BAD_DAY_TIMES = [
    ("25:00", "hours are 00-23", "hour out of range"),
    ("12:60", "minutes and seconds 00-59", "minute out of range"),
    ("24:00", "write 00:00 for midnight", "24:00 is a common slip"),
    ("dusk+x", "'x' is not a duration", "offset without a unit"),
    ("dusk+15", "'15' has no unit; write 15s", "offset number without a unit"),
    ("dusc", "did you mean 'dusk'?", "typo of a sun event"),
    ("noonish", "sunrise, sunset, dawn, dusk", "unknown word lists the events"),
    (
        "dusk+7h",
        "the offset '7h' is longer than 6h",
        "an offset that moves the event to another day",
    ),
    ("7pm", "HH:MM", "not a time format we read"),
]


@pytest.mark.parametrize(("text", "fragment", "reason"), BAD_DAY_TIMES)
def test_bad_day_time_says_what_is_allowed(text: str, fragment: str, reason: str) -> None:
    with pytest.raises(ValueError) as info:
        parse_day_time(text)
    assert fragment in str(info.value), reason


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("90s", timedelta(seconds=90)),
        ("15m", timedelta(minutes=15)),
        ("1h", timedelta(hours=1)),
        ("1h30m", timedelta(minutes=90)),
        ("2d", timedelta(days=2)),
        (" 1H 5S ", timedelta(hours=1, seconds=5)),
    ],
)
def test_duration_parses(text: str, expected: timedelta) -> None:
    assert parse_duration(text) == expected


@pytest.mark.parametrize("text", ["", "90", "1x", "m", "1m1h", "-5m"])
def test_bad_duration_is_refused(text: str) -> None:
    with pytest.raises(ValueError, match="duration"):
        parse_duration(text)


@pytest.mark.parametrize(
    ("value", "text"),
    [(timedelta(seconds=90), "1m30s"), (timedelta(hours=25), "1d1h"), (timedelta(0), "0s")],
)
def test_duration_formats_shortest(value: timedelta, text: str) -> None:
    assert format_duration(value) == text
    assert parse_duration(text) == value


# The examples the documentation shows: (YAML-shaped input, kind, why)
EXAMPLES: list[tuple[dict[str, Any], str, str]] = [
    (
        {"window": {"from": "22:00", "to": "06:00"}, "days": ["mon", "tue", "wed", "thu", "fri"]},
        "window",
        "night window on weekdays",
    ),
    ({"cron": "0 3 * * *", "except": [date(2026, 12, 25)]}, "trigger", "cron with a holiday"),
    ({"every": "1h", "window": {"from": "07:00", "to": "19:00"}}, "trigger", "hourly by day"),
    ({"window": {"from": "dusk+15m", "to": "dawn"}}, "window", "dusk to dawn"),
    (
        {"at": ["06:30", "sunset-5m"], "dates": {"from": "2026-04-01", "to": "2026-09-30"}},
        "trigger",
        "fixed and sun times in a season",
    ),
    ({"at": "dusk", "days": "mon-fri"}, "trigger", "one time, a day range"),
    ({"every": "15m", "anchor": "00:05"}, "trigger", "anchored interval"),
]


@pytest.mark.parametrize(("data", "kind", "reason"), EXAMPLES)
def test_examples_validate_and_round_trip(data: dict[str, Any], kind: str, reason: str) -> None:
    schedule = Schedule.model_validate(data)
    assert schedule.kind == kind, reason
    dumped = schedule.model_dump(mode="json", by_alias=True, exclude_none=True)
    assert Schedule.model_validate(dumped) == schedule, "what we write back reads back the same"
    assert schedule.describe()


def test_fields_hold_parsed_values() -> None:
    schedule = Schedule.model_validate(
        {"at": "sunset-5m", "days": "fri-mon", "except": "2026-12-25"}
    )
    assert schedule.at == (DayTime(sun=SunEvent.SUNSET, offset=-timedelta(minutes=5)),)
    assert schedule.days == (Weekday.MON, Weekday.FRI, Weekday.SAT, Weekday.SUN)
    assert schedule.exclude == (date(2026, 12, 25),)


@pytest.mark.parametrize(
    ("days", "expected"),
    [
        ("mon-fri", ["mon", "tue", "wed", "thu", "fri"]),
        ("sat,sun", ["sat", "sun"]),
        (["Sunday", "monday"], ["mon", "sun"]),
        ("fri-mon", ["mon", "fri", "sat", "sun"]),
        (["tue", "tue"], ["tue"]),
    ],
)
def test_days_forms(days: object, expected: list[str]) -> None:
    schedule = Schedule.model_validate({"at": "12:00", "days": days})
    assert [d.value for d in schedule.days or ()] == expected


# (input, field path pydantic reports, fragment of the message, why)
INVALID: list[tuple[dict[str, Any], str, str, str]] = [
    ({"window": {"from": "25:00", "to": "06:00"}}, "window.from", "hours are 00-23", "bad hour"),
    ({"at": ["06:00", "dusk+x"]}, "at.1", "'x' is not a duration", "bad offset, item named"),
    ({"at": "12:00", "days": ["mon", "thrusday"]}, "days", "did you mean 'thursday'", "typo"),
    ({"at": "12:00", "days": ["mnday"]}, "days", "use mon, tue", "lists the weekdays"),
    ({"cron": "0 3 * *"}, "cron", "has 4 field(s); write 5", "missing field"),
    ({"cron": "61 * * * *"}, "cron", "minute field '61'", "names the cron field"),
    ({"cron": "0 25 * * *"}, "cron", "hour field '25'", "hour field"),
    ({"cron": "0 0 * * 8"}, "cron", "use 0-7 (0 and 7 are Sunday)", "weekday number"),
    ({"cron": "0 0 30 2 *"}, "cron", "never fires", "impossible date"),
    ({"every": 90}, "every", "has no unit", "bare number"),
    ({"every": "0s"}, "every", "duration '0s' is shorter than 1s", "zero interval"),
    ({"every": "25h"}, "every", "duration '25h' is longer than 1d", "longer than a day"),
    ({"cron": "0 3 * * *", "at": "03:00"}, "", "give one trigger, not cron and at", "two"),
    ({"days": ["mon"]}, "", "needs a window", "nothing to run"),
    ({"at": "12:00", "anchor": "00:05"}, "", "anchor only applies to every", "stray anchor"),
    ({"every": "1h", "anchor": "dusk"}, "anchor", "not a sun event", "anchor must be a clock"),
    ({"at": []}, "at", "at is empty", "empty list"),
    ({"at": "12:00", "days": []}, "days", "days is empty", "empty days"),
    (
        {"at": "12:00", "dates": {"from": "2026-05-01", "to": "2026-04-01"}},
        "dates",
        "is after to",
        "range order",
    ),
    (
        {"at": "12:00", "dates": {"to": "9999-12-31"}},
        "dates.to",
        "date 9999-12-31 is outside the years 1900-9990; leave it out for a range open",
        "the calendar looks past an end; Python's dates stop at 9999",
    ),
    (
        {"at": "12:00", "except": ["2026-12-25", "1066-10-14"]},
        "except.1",
        "date 1066-10-14 is outside the years 1900-9990",
        "an excluded date out of reach, item named",
    ),
    ({"at": "12:00", "whenever": 1}, "whenever", "Extra inputs are not permitted", "unknown key"),
    ({"window": {"from": "22:00", "until": "06:00"}}, "window.to", "Field required", "missing to"),
]


@pytest.mark.parametrize(("data", "loc", "fragment", "reason"), INVALID)
def test_invalid_schedule_names_field(
    data: dict[str, Any], loc: str, fragment: str, reason: str
) -> None:
    with pytest.raises(ValidationError) as info:
        Schedule.model_validate(data)
    errors = info.value.errors()
    locs = [".".join(str(p) for p in e["loc"]) for e in errors]
    assert loc in locs, f"{reason}: {locs}"
    assert any(fragment in e["msg"] for e in errors), f"{reason}: {errors}"


def test_schedule_is_frozen_and_hashable() -> None:
    schedule = Schedule.model_validate({"cron": "0 3 * * *"})
    with pytest.raises(ValidationError):
        schedule.cron = "0 4 * * *"  # type: ignore[misc]
    assert hash(schedule) == hash(Schedule.model_validate({"cron": "0  3 * * *"}))


def test_place_valid() -> None:
    place = Place(timezone="Europe/London", latitude=51.5, longitude=-0.12)
    assert place.zone.key == "Europe/London"
    assert place.elevation is None


@pytest.mark.parametrize(
    ("data", "loc", "fragment"),
    [
        ({"timezone": "Europe/Londn"}, "timezone", "did you mean 'Europe/London'"),
        ({"timezone": "GMT+1 please"}, "timezone", "IANA name"),
        ({"latitude": 91}, "latitude", "less than or equal to 90"),
        ({"longitude": -181}, "longitude", "greater than or equal to -180"),
        ({"elevation": -5}, "elevation", "greater than or equal to 0"),
    ],
)
def test_place_invalid(data: dict[str, Any], loc: str, fragment: str) -> None:
    base: dict[str, Any] = {"timezone": "Europe/London", "latitude": 51.5, "longitude": 0.0}
    with pytest.raises(ValidationError) as info:
        Place.model_validate(base | data)
    (error,) = info.value.errors()
    assert error["loc"] == (loc,)
    assert fragment in error["msg"]


def test_calendar_modules_are_pure() -> None:
    """No clock, I/O, threads or databases: the caller passes every instant."""
    import ast
    import importlib

    allowed = {
        "__future__", "collections", "dataclasses", "datetime", "difflib", "enum",
        "functools", "math", "re", "typing", "zoneinfo", "pydantic", "apscheduler",
        "astral", "scheduler",
    }  # fmt: skip
    for name in ("scheduler.tour.calendar", "scheduler.tour.schedule"):
        module = importlib.import_module(name)
        assert module.__file__ is not None
        tree = ast.parse(Path(module.__file__).read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                roots = {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom):
                roots = {(node.module or "").split(".")[0]}
            else:
                continue
            assert roots <= allowed, f"{name} imports {roots - allowed}"
            if "scheduler" in roots and isinstance(node, ast.ImportFrom):
                assert (node.module or "").startswith("scheduler.tour."), node.module
