"""Occurrences across DST changes, midnight and date filters, in three hemispheres' zones.

Expected values are local ISO times with their offsets, worked out by hand from the
zones' rules: Europe/London 2026-03-29 01:00 GMT -> 02:00 BST and 2026-10-25
02:00 BST -> 01:00 GMT; America/New_York 2026-03-08 02:00 EST -> 03:00 EDT and
2026-11-01 02:00 EDT -> 01:00 EST; Australia/Sydney 2026-04-05 03:00 AEDT -> 02:00
AEST and 2026-10-04 02:00 AEST -> 03:00 AEDT; America/Santiago 2026-09-06 00:00 -04
-> 01:00 -03.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import pytest

from scheduler.tour.calendar import (
    Occurrence,
    active_at,
    local_instant,
    next_occurrences,
    occurrences,
    previous_occurrence,
)
from scheduler.tour.schedule import Place, Schedule

LONDON = Place(timezone="Europe/London", latitude=51.5074, longitude=-0.1278)
NEW_YORK = Place(timezone="America/New_York", latitude=40.7128, longitude=-74.006)
SYDNEY = Place(timezone="Australia/Sydney", latitude=-33.8688, longitude=151.2093)
# Chile moves its clocks at midnight: 2026-09-06 00:00 -04 -> 01:00 -03.
SANTIAGO = Place(timezone="America/Santiago", latitude=-33.45, longitude=-70.67)
KOLKATA = Place(timezone="Asia/Kolkata", latitude=22.57, longitude=88.36)


def local(occ: Occurrence, place: Place) -> tuple[str, str | None]:
    start = occ.start.astimezone(place.zone).isoformat(timespec="minutes")
    end = None if occ.end is None else occ.end.astimezone(place.zone).isoformat("T", "minutes")
    return start, end


def instant(text: str) -> datetime:
    value = datetime.fromisoformat(text)
    assert value.tzinfo is not None
    return value


def run(data: dict[str, Any], place: Place, start: str, end: str) -> list[tuple[str, str | None]]:
    schedule = Schedule.model_validate(data)
    return [local(o, place) for o in occurrences(schedule, place, instant(start), instant(end))]


# (schedule, place, from, to, expected local occurrences, why)
TRIGGERS: list[tuple[dict[str, Any], Place, str, str, list[str], str]] = [
    (
        {"at": "01:30"},
        LONDON,
        "2026-03-28T12:00Z",
        "2026-03-30T12:00Z",
        ["2026-03-29T02:00+01:00", "2026-03-30T01:30+01:00"],
        "London 01:30 does not exist on 03-29: runs once at the transition, 02:00 BST",
    ),
    (
        {"at": "02:30"},
        LONDON,
        "2026-03-29T00:00Z",
        "2026-03-29T12:00Z",
        ["2026-03-29T02:30+01:00"],
        "London's gap is 01:00-02:00, so 02:30 exists on the spring day",
    ),
    (
        {"cron": "30 1 * * *"},
        LONDON,
        "2026-03-28T12:00Z",
        "2026-03-30T12:00Z",
        ["2026-03-29T02:00+01:00", "2026-03-30T01:30+01:00"],
        "cron follows the same gap rule as at",
    ),
    (
        {"cron": "*/20 1 * * *"},
        LONDON,
        "2026-03-29T00:00Z",
        "2026-03-29T12:00Z",
        ["2026-03-29T02:00+01:00"],
        "three fires inside one gap happen once, at the transition",
    ),
    (
        {"cron": "0 * * * *"},
        LONDON,
        "2026-03-28T23:30Z",
        "2026-03-29T02:30Z",
        ["2026-03-29T00:00+00:00", "2026-03-29T02:00+01:00", "2026-03-29T03:00+01:00"],
        "hourly cron on the spring day: the skipped 01:00 and 02:00 fall on one instant",
    ),
    (
        {"at": "01:30"},
        LONDON,
        "2026-10-24T12:00Z",
        "2026-10-25T12:00Z",
        ["2026-10-25T01:30+01:00"],
        "autumn 01:30 happens twice: runs once, at the first (BST)",
    ),
    (
        {"cron": "30 1 * * *"},
        LONDON,
        "2026-10-24T12:00Z",
        "2026-10-26T12:00Z",
        ["2026-10-25T01:30+01:00", "2026-10-26T01:30+00:00"],
        "cron 01:30 runs once on the repeat day (APScheduler 3.11 alone would loop)",
    ),
    (
        {"cron": "0 * * * *"},
        LONDON,
        "2026-10-24T23:30Z",
        "2026-10-25T02:30Z",
        ["2026-10-25T01:00+01:00", "2026-10-25T02:00+00:00"],
        "cron is wall-clock: the doubled 01:00 fires once (as vixie cron does)",
    ),
    (
        {"every": "1h"},
        LONDON,
        "2026-10-24T23:30Z",
        "2026-10-25T02:30Z",
        ["2026-10-25T01:00+01:00", "2026-10-25T01:00+00:00", "2026-10-25T02:00+00:00"],
        "every counts real time: it fires in both passes of the doubled hour",
    ),
    (
        {"every": "1h"},
        LONDON,
        "2026-03-28T23:30Z",
        "2026-03-29T02:30Z",
        ["2026-03-29T00:00+00:00", "2026-03-29T02:00+01:00", "2026-03-29T03:00+01:00"],
        "every 1h from midnight on the spring day: 60 real minutes apart",
    ),
    (
        {"at": "02:30"},
        NEW_YORK,
        "2026-03-07T12:00Z",
        "2026-03-09T12:00Z",
        ["2026-03-08T03:00-04:00", "2026-03-09T02:30-04:00"],
        "New York 02:30 on spring-forward day runs at 03:00 EDT, once",
    ),
    (
        {"cron": "30 2 * * *"},
        NEW_YORK,
        "2026-03-07T12:00Z",
        "2026-03-09T12:00Z",
        ["2026-03-08T03:00-04:00", "2026-03-09T02:30-04:00"],
        "the same as cron (APScheduler 3.11 alone gives 03:30)",
    ),
    (
        {"at": "01:30"},
        NEW_YORK,
        "2026-10-31T12:00Z",
        "2026-11-01T12:00Z",
        ["2026-11-01T01:30-04:00"],
        "New York's repeated 01:30 runs once, at the first (EDT)",
    ),
    (
        {"at": "02:30"},
        SYDNEY,
        "2026-10-03T00:00Z",
        "2026-10-04T12:00Z",
        ["2026-10-04T03:00+11:00"],
        "Sydney springs forward in October: 02:30 runs at 03:00 AEDT",
    ),
    (
        {"at": "02:30"},
        SYDNEY,
        "2026-04-04T00:00Z",
        "2026-04-05T12:00Z",
        ["2026-04-05T02:30+11:00"],
        "Sydney repeats 02:00-03:00 in April: 02:30 runs once, at the first (AEDT)",
    ),
    (
        {"every": "7h"},
        KOLKATA,
        "2026-05-01T00:00+05:30",
        "2026-05-02T08:00+05:30",
        [
            "2026-05-01T00:00+05:30",
            "2026-05-01T07:00+05:30",
            "2026-05-01T14:00+05:30",
            "2026-05-01T21:00+05:30",
            "2026-05-02T00:00+05:30",
            "2026-05-02T07:00+05:30",
        ],
        "every restarts at the anchor each day (as cron */7 does)",
    ),
    (
        {"every": "15m", "anchor": "00:05"},
        LONDON,
        "2026-01-05T00:00Z",
        "2026-01-05T00:40Z",
        ["2026-01-05T00:05+00:00", "2026-01-05T00:20+00:00", "2026-01-05T00:35+00:00"],
        "anchor shifts the grid",
    ),
    (
        {"every": "1h", "window": {"from": "07:00", "to": "10:00"}},
        LONDON,
        "2026-01-05T00:00Z",
        "2026-01-06T00:00Z",
        ["2026-01-05T07:00+00:00", "2026-01-05T08:00+00:00", "2026-01-05T09:00+00:00"],
        "every inside a window counts from its start; the end is not a fire",
    ),
    (
        {"every": "45m", "window": {"from": "07:10", "to": "09:00"}, "anchor": "00:00"},
        LONDON,
        "2026-01-05T00:00Z",
        "2026-01-06T00:00Z",
        ["2026-01-05T07:30+00:00", "2026-01-05T08:15+00:00"],
        "with an anchor the grid is the day's, filtered by the window",
    ),
    (
        {"cron": "0 23 * * *", "window": {"from": "22:00", "to": "06:00"}, "days": ["fri"]},
        LONDON,
        "2026-01-05T00:00Z",
        "2026-01-12T00:00Z",
        ["2026-01-09T23:00+00:00"],
        "a window picks the nights a cron may fire in",
    ),
    (
        {"at": ["23:30", "01:00"], "window": {"from": "22:00", "to": "06:00"}, "days": "fri"},
        LONDON,
        "2026-01-05T00:00Z",
        "2026-01-12T00:00Z",
        ["2026-01-09T23:30+00:00", "2026-01-10T01:00+00:00"],
        "days apply to the window's start date, so Saturday 01:00 belongs to Friday night",
    ),
    (
        {"at": "12:00", "days": "sat-sun"},
        LONDON,
        "2026-01-05T00:00Z",
        "2026-01-12T00:00Z",
        ["2026-01-10T12:00+00:00", "2026-01-11T12:00+00:00"],
        "days filter trigger dates",
    ),
    (
        {"cron": "0 3 * * *", "except": ["2026-12-25"]},
        LONDON,
        "2026-12-24T00:00Z",
        "2026-12-27T00:00Z",
        ["2026-12-24T03:00+00:00", "2026-12-26T03:00+00:00"],
        "exclusion date",
    ),
    (
        {"at": "12:00", "dates": {"from": "2026-04-01", "to": "2026-04-02"}},
        LONDON,
        "2026-03-30T00:00Z",
        "2026-04-05T00:00Z",
        ["2026-04-01T12:00+01:00", "2026-04-02T12:00+01:00"],
        "date range includes both ends",
    ),
    (
        {"cron": "0 12 * * 0"},
        LONDON,
        "2026-01-05T00:00Z",
        "2026-01-12T00:00Z",
        ["2026-01-11T12:00+00:00"],
        "crontab 0 is Sunday (APScheduler 3 alone reads it as Monday)",
    ),
    (
        {"cron": "0 12 * * 7"},
        LONDON,
        "2026-01-05T00:00Z",
        "2026-01-12T00:00Z",
        ["2026-01-11T12:00+00:00"],
        "crontab 7 is Sunday too",
    ),
    (
        {"cron": "0 12 * * 5-1"},
        LONDON,
        "2026-01-05T00:00Z",
        "2026-01-12T00:00Z",
        [
            "2026-01-05T12:00+00:00",
            "2026-01-09T12:00+00:00",
            "2026-01-10T12:00+00:00",
            "2026-01-11T12:00+00:00",
        ],
        "a wrapping weekday range: Friday to Monday",
    ),
    (
        {"cron": "0 12 * * */3"},
        LONDON,
        "2026-01-05T00:00Z",
        "2026-01-12T00:00Z",
        ["2026-01-07T12:00+00:00", "2026-01-10T12:00+00:00", "2026-01-11T12:00+00:00"],
        "*/3 counts from Sunday as crontab does: sun, wed, sat",
    ),
]


@pytest.mark.parametrize(
    ("data", "place", "start", "end", "expected", "reason"),
    TRIGGERS,
    ids=[row[-1][:60] for row in TRIGGERS],
)
def test_trigger_occurrences(
    *, data: dict[str, Any], place: Place, start: str, end: str, expected: list[str], reason: str
) -> None:
    assert run(data, place, start, end) == [(e, None) for e in expected], reason


NIGHT = {"window": {"from": "22:00", "to": "06:00"}}

# (schedule, place, from, to, expected (start, end) local pairs, why)
WINDOWS: list[tuple[dict[str, Any], Place, str, str, list[tuple[str, str]], str]] = [
    (
        NIGHT,
        LONDON,
        "2026-10-24T12:00Z",
        "2026-10-24T23:00Z",
        [("2026-10-24T22:00+01:00", "2026-10-25T06:00+00:00")],
        "autumn night in London: 9 h",
    ),
    (
        NIGHT,
        LONDON,
        "2026-03-28T12:00Z",
        "2026-03-28T23:00Z",
        [("2026-03-28T22:00+00:00", "2026-03-29T06:00+01:00")],
        "spring night in London: 7 h",
    ),
    (
        NIGHT,
        NEW_YORK,
        "2026-10-31T12:00Z",
        "2026-11-01T04:00Z",
        [("2026-10-31T22:00-04:00", "2026-11-01T06:00-05:00")],
        "autumn night in New York: 9 h",
    ),
    (
        NIGHT,
        SYDNEY,
        "2026-10-03T00:00Z",
        "2026-10-03T13:00Z",
        [("2026-10-03T22:00+10:00", "2026-10-04T06:00+11:00")],
        "Sydney's spring night (October): 7 h",
    ),
    (
        NIGHT,
        SYDNEY,
        "2026-04-04T00:00Z",
        "2026-04-04T12:00Z",
        [("2026-04-04T22:00+11:00", "2026-04-05T06:00+10:00")],
        "Sydney's autumn night (April): 9 h",
    ),
    (
        {"window": {"from": "20:00", "to": "01:30"}},
        LONDON,
        "2026-03-28T12:00Z",
        "2026-03-28T21:00Z",
        [("2026-03-28T20:00+00:00", "2026-03-29T02:00+01:00")],
        "an end inside the gap closes at the transition",
    ),
    (
        {"window": {"from": "01:15", "to": "01:45"}},
        LONDON,
        "2026-03-28T12:00Z",
        "2026-03-30T12:00Z",
        [("2026-03-30T01:15+01:00", "2026-03-30T01:45+01:00")],
        "a window wholly inside the gap does not happen on the spring day (not 23 h 45 m)",
    ),
    (
        {"window": {"from": "02:10", "to": "02:50"}, "days": ["sun"]},
        NEW_YORK,
        "2026-03-07T12:00Z",
        "2026-03-16T12:00Z",
        [("2026-03-15T02:10-04:00", "2026-03-15T02:50-04:00")],
        "New York's gap is 02:00-03:00: a Sunday window inside it waits a week",
    ),
    (
        {"window": {"from": "00:00", "to": "00:00"}},
        SANTIAGO,
        "2026-09-06T03:30Z",
        "2026-09-06T05:00Z",
        [
            ("2026-09-05T00:00-04:00", "2026-09-06T01:00-03:00"),
            ("2026-09-06T01:00-03:00", "2026-09-07T00:00-03:00"),
        ],
        "a whole day when midnight is in the gap: the day opens at the transition, days abut",
    ),
    (
        {"window": {"from": "01:30", "to": "03:00"}},
        LONDON,
        "2026-10-25T00:00Z",
        "2026-10-25T12:00Z",
        [("2026-10-25T01:30+01:00", "2026-10-25T03:00+00:00")],
        "a start in the repeat hour opens at the first 01:30: 2.5 h",
    ),
    (
        NIGHT,
        LONDON,
        "2026-01-06T03:00Z",
        "2026-01-06T04:00Z",
        [("2026-01-05T22:00+00:00", "2026-01-06T06:00+00:00")],
        "the window open at start is included (what should be running now)",
    ),
    (
        NIGHT | {"days": ["fri"]},
        LONDON,
        "2026-01-10T03:00Z",
        "2026-01-11T12:00Z",
        [("2026-01-09T22:00+00:00", "2026-01-10T06:00+00:00")],
        "days apply to the start date: Friday's night runs into Saturday, none starts Sat",
    ),
    (
        NIGHT | {"except": ["2026-12-25"]},
        LONDON,
        "2026-12-24T12:00Z",
        "2026-12-26T23:00Z",
        [
            ("2026-12-24T22:00+00:00", "2026-12-25T06:00+00:00"),
            ("2026-12-26T22:00+00:00", "2026-12-27T06:00+00:00"),
        ],
        "an excluded date drops the window starting that date, not the one ending it",
    ),
    (
        {"window": {"from": "00:00", "to": "00:00"}},
        LONDON,
        "2026-03-28T12:00Z",
        "2026-03-29T12:00Z",
        [
            ("2026-03-28T00:00+00:00", "2026-03-29T00:00+00:00"),
            ("2026-03-29T00:00+00:00", "2026-03-30T00:00+01:00"),
        ],
        "00:00 to 00:00 is a whole day (23 h on the spring day); days abut, not overlap",
    ),
    (
        {"window": {"from": "07:00", "to": "19:00"}},
        LONDON,
        "2026-01-05T19:00Z",
        "2026-01-06T07:00Z",
        [],
        "a window that ends exactly at start is not open; one opening at end is not in",
    ),
]


@pytest.mark.parametrize(
    ("data", "place", "start", "end", "expected", "reason"),
    WINDOWS,
    ids=[row[-1][:60] for row in WINDOWS],
)
def test_window_occurrences(
    *,
    data: dict[str, Any],
    place: Place,
    start: str,
    end: str,
    expected: list[tuple[str, str]],
    reason: str,
) -> None:
    assert run(data, place, start, end) == expected, reason


@pytest.mark.parametrize(
    ("place", "night_of", "hours"),
    [
        (LONDON, "2026-10-24", 9),
        (LONDON, "2026-03-28", 7),
        (LONDON, "2026-06-01", 8),
        (NEW_YORK, "2026-10-31", 9),
        (NEW_YORK, "2026-03-07", 7),
        (SYDNEY, "2026-04-04", 9),
        (SYDNEY, "2026-10-03", 7),
    ],
)
def test_night_length_is_real_elapsed_time(place: Place, night_of: str, hours: int) -> None:
    day = datetime.fromisoformat(night_of).replace(hour=21, tzinfo=place.zone)
    schedule = Schedule.model_validate(NIGHT)
    (window,) = occurrences(schedule, place, day, day + timedelta(hours=2))
    assert window.duration == timedelta(hours=hours)


@pytest.mark.parametrize(
    ("wall", "zone", "expected_utc", "reason"),
    [
        ("2026-03-29T01:30", "Europe/London", "2026-03-29T01:00Z", "gap: the transition"),
        ("2026-03-29T01:00", "Europe/London", "2026-03-29T01:00Z", "the gap's first second"),
        ("2026-03-29T01:59:59", "Europe/London", "2026-03-29T01:00Z", "its last second"),
        ("2026-03-29T02:00", "Europe/London", "2026-03-29T01:00Z", "first valid wall time"),
        ("2026-10-25T01:30", "Europe/London", "2026-10-25T00:30Z", "repeat: the first"),
        ("2026-10-25T02:00", "Europe/London", "2026-10-25T02:00Z", "after the repeat"),
        ("2026-10-04T02:15", "Australia/Lord_Howe", "2026-10-03T15:30Z", "30-minute gap"),
        ("2026-06-01T12:00", "Asia/Kolkata", "2026-06-01T06:30Z", "no DST, half-hour zone"),
    ],
)
def test_local_instant(wall: str, zone: str, expected_utc: str, reason: str) -> None:
    from zoneinfo import ZoneInfo

    got = local_instant(datetime.fromisoformat(wall), ZoneInfo(zone))
    assert got == instant(expected_utc), reason
    assert got.tzinfo is UTC


def test_active_at_night_window() -> None:
    schedule = Schedule.model_validate(NIGHT | {"days": ["fri"]})
    saturday_3am = instant("2026-01-10T03:00Z")
    window = active_at(schedule, LONDON, saturday_3am)
    assert window is not None
    assert local(window, LONDON) == ("2026-01-09T22:00+00:00", "2026-01-10T06:00+00:00")
    assert active_at(schedule, LONDON, instant("2026-01-10T06:00Z")) is None, "end is open"
    assert active_at(schedule, LONDON, instant("2026-01-09T22:00Z")) == window, "start is in"
    assert active_at(schedule, LONDON, instant("2026-01-11T03:00Z")) is None, "no Sat night"


def test_active_at_is_none_for_triggers() -> None:
    schedule = Schedule.model_validate({"cron": "* * * * *"})
    assert active_at(schedule, LONDON, instant("2026-01-10T03:00Z")) is None


def test_next_occurrences_includes_the_open_window_and_spans_weeks() -> None:
    schedule = Schedule.model_validate(NIGHT | {"days": ["sun"]})
    got = next_occurrences(schedule, LONDON, instant("2026-01-05T03:00Z"), 3)
    assert [local(o, LONDON)[0] for o in got] == [
        "2026-01-04T22:00+00:00",
        "2026-01-11T22:00+00:00",
        "2026-01-18T22:00+00:00",
    ]


def test_next_occurrences_of_a_rare_cron() -> None:
    schedule = Schedule.model_validate({"cron": "0 0 29 2 *"})
    got = next_occurrences(schedule, LONDON, instant("2026-06-01T00:00Z"), 2)
    assert [local(o, LONDON)[0] for o in got] == [
        "2028-02-29T00:00+00:00",
        "2032-02-29T00:00+00:00",
    ]


def test_next_occurrences_stop_after_the_last_date() -> None:
    schedule = Schedule.model_validate({"at": "12:00", "dates": {"to": "2026-01-06"}})
    got = next_occurrences(schedule, LONDON, instant("2026-01-05T00:00Z"), 10)
    assert len(got) == 2
    assert next_occurrences(schedule, LONDON, instant("2027-01-05T00:00Z"), 10) == []


def test_next_occurrences_jump_to_the_first_date() -> None:
    schedule = Schedule.model_validate({"at": "12:00", "dates": {"from": "2031-05-01"}})
    (got,) = next_occurrences(schedule, LONDON, instant("2026-01-05T00:00Z"), 1)
    assert local(got, LONDON)[0] == "2031-05-01T12:00+01:00"


def test_previous_occurrence() -> None:
    schedule = Schedule.model_validate({"cron": "0 3 * * *"})
    got = previous_occurrence(schedule, LONDON, instant("2026-01-05T03:01Z"))
    assert got == Occurrence(instant("2026-01-05T03:00Z"))
    exact = previous_occurrence(schedule, LONDON, instant("2026-01-05T03:00Z"))
    assert exact == got, "a trigger at the instant itself counts"
    seasonal = Schedule.model_validate({"at": "12:00", "dates": {"to": "2026-01-06"}})
    last = previous_occurrence(seasonal, LONDON, instant("2026-08-01T00:00Z"))
    assert last == Occurrence(instant("2026-01-06T12:00Z"))
    future = Schedule.model_validate({"at": "12:00", "dates": {"from": "2027-01-06"}})
    assert previous_occurrence(future, LONDON, instant("2026-08-01T00:00Z")) is None


def test_naive_instants_are_refused() -> None:
    schedule = Schedule.model_validate(NIGHT)
    with pytest.raises(ValueError, match="start must be an aware datetime"):
        occurrences(schedule, LONDON, datetime(2026, 1, 1), instant("2026-01-02T00:00Z"))


def test_empty_range() -> None:
    schedule = Schedule.model_validate({"cron": "* * * * *"})
    t = instant("2026-01-05T00:00Z")
    assert occurrences(schedule, LONDON, t, t) == []
    assert occurrences(schedule, LONDON, t, t - timedelta(hours=1)) == []
    assert next_occurrences(schedule, LONDON, t, 0) == []


def test_results_are_utc() -> None:
    schedule = Schedule.model_validate(NIGHT)
    start = datetime(2026, 1, 5, 12, tzinfo=SYDNEY.zone)
    for occ in occurrences(schedule, SYDNEY, start, start + timedelta(days=2)):
        assert occ.start.tzinfo is UTC
        assert occ.end is not None
        assert occ.end.tzinfo is UTC


def test_calendar_trigger_fires_once_in_the_repeat_hour() -> None:
    from scheduler.tour.aptrigger import CalendarTrigger

    trigger = CalendarTrigger(Schedule.model_validate({"cron": "30 1 * * *"}), LONDON)
    now = instant("2026-10-24T12:00Z")
    fires: list[datetime] = []
    previous = None
    for _ in range(3):
        fire = trigger.get_next_fire_time(previous, now)
        assert fire is not None
        fires.append(fire)
        previous, now = fire, fire
    assert fires == [
        instant("2026-10-25T00:30Z"),
        instant("2026-10-26T01:30Z"),
        instant("2026-10-27T01:30Z"),
    ]


def test_calendar_trigger_skips_an_open_window_and_ends() -> None:
    from scheduler.tour.aptrigger import CalendarTrigger

    night = CalendarTrigger(Schedule.model_validate(NIGHT), LONDON)
    fire = night.get_next_fire_time(None, instant("2026-01-06T03:00Z"))
    assert fire == instant("2026-01-06T22:00Z"), "the open window is resumed, not fired"
    once = CalendarTrigger(
        Schedule.model_validate({"at": "12:00", "dates": {"to": "2026-01-06"}}), LONDON
    )
    assert (
        once.get_next_fire_time(instant("2026-01-06T12:00Z"), instant("2026-01-06T12:00Z")) is None
    )
