"""Sun events: known values, offsets applied as written, polar day and night."""

from __future__ import annotations

import itertools
from datetime import UTC, date, datetime, timedelta

import pytest
from astral import Observer
from astral import sun as astral_sun

from scheduler.tour.calendar import next_occurrences, occurrences, sun_time
from scheduler.tour.schedule import Place, Schedule, SunEvent

LONDON = Place(timezone="Europe/London", latitude=51.5074, longitude=-0.1278)
SYDNEY = Place(timezone="Australia/Sydney", latitude=-33.8688, longitude=151.2093)
TROMSO = Place(timezone="Europe/Oslo", latitude=69.6492, longitude=18.9553)

ONE_SECOND = timedelta(seconds=1)  # sun_time rounds to whole seconds


# Published almanac times (HM Nautical Almanac Office / Geoscience Australia tables),
# to the minute; astral agrees within a couple of minutes.
@pytest.mark.parametrize(
    ("place", "day", "event", "local_hhmm"),
    [
        (LONDON, date(2026, 6, 21), SunEvent.SUNRISE, "04:43"),
        (LONDON, date(2026, 6, 21), SunEvent.SUNSET, "21:21"),
        (LONDON, date(2026, 12, 21), SunEvent.SUNRISE, "08:04"),
        (LONDON, date(2026, 12, 21), SunEvent.SUNSET, "15:54"),
        (SYDNEY, date(2026, 6, 21), SunEvent.SUNRISE, "07:00"),
        (SYDNEY, date(2026, 6, 21), SunEvent.SUNSET, "16:54"),
    ],
)
def test_known_sun_times(place: Place, day: date, event: SunEvent, local_hhmm: str) -> None:
    got = sun_time(event, day, place)
    assert got is not None
    hour, minute = map(int, local_hhmm.split(":"))
    expected = datetime(day.year, day.month, day.day, hour, minute, tzinfo=place.zone)
    assert abs(got - expected) <= timedelta(minutes=3)
    assert got.astimezone(place.zone).date() == day, "the event of that local date"


@pytest.mark.parametrize("place", [LONDON, SYDNEY])
@pytest.mark.parametrize("month", range(1, 13))
def test_order_of_a_day(place: Place, month: int) -> None:
    day = date(2026, month, 15)
    dawn, sunrise, sunset, dusk = (
        sun_time(e, day, place)
        for e in (SunEvent.DAWN, SunEvent.SUNRISE, SunEvent.SUNSET, SunEvent.DUSK)
    )
    assert dawn is not None and sunrise is not None and sunset is not None and dusk is not None
    assert dawn < sunrise < sunset < dusk


def _astral(event: str, day: date, place: Place) -> datetime:
    observer = Observer(place.latitude, place.longitude, 0.0)
    value: datetime = getattr(astral_sun, event)(observer, day, tzinfo=place.zone)
    return value.astimezone(UTC)


def test_at_offsets_are_applied() -> None:
    schedule = Schedule.model_validate({"at": ["sunset-5m", "sunrise+1h30m"]})
    start = datetime(2026, 5, 10, tzinfo=LONDON.zone)
    got = [o.start for o in occurrences(schedule, LONDON, start, start + timedelta(days=1))]
    day = date(2026, 5, 10)
    expected = [
        _astral("sunrise", day, LONDON) + timedelta(minutes=90),
        _astral("sunset", day, LONDON) - timedelta(minutes=5),
    ]
    assert len(got) == 2
    for g, e in zip(got, expected, strict=True):
        assert abs(g - e) <= ONE_SECOND


def test_dusk_to_dawn_window() -> None:
    schedule = Schedule.model_validate({"window": {"from": "dusk+15m", "to": "dawn"}})
    start = datetime(2026, 11, 2, 12, tzinfo=LONDON.zone)
    (window,) = occurrences(schedule, LONDON, start, start + timedelta(hours=12))
    assert window.end is not None
    dusk = _astral("dusk", date(2026, 11, 2), LONDON)
    assert abs(window.start - (dusk + timedelta(minutes=15))) <= ONE_SECOND
    assert abs(window.end - _astral("dawn", date(2026, 11, 3), LONDON)) <= ONE_SECOND
    assert timedelta(hours=12) < window.end - window.start < timedelta(hours=14)


def test_elevation_widens_the_day() -> None:
    hill = LONDON.model_copy(update={"elevation": 800.0})
    day = date(2026, 3, 1)
    low_rise, high_rise = (sun_time(SunEvent.SUNRISE, day, p) for p in (LONDON, hill))
    low_set, high_set = (sun_time(SunEvent.SUNSET, day, p) for p in (LONDON, hill))
    assert low_rise and high_rise and low_set and high_set
    assert high_rise < low_rise and high_set > low_set


def test_polar_day_has_no_dusk_and_skips_quietly() -> None:
    assert sun_time(SunEvent.DUSK, date(2026, 6, 21), TROMSO) is None
    assert sun_time(SunEvent.SUNSET, date(2026, 6, 21), TROMSO) is None
    june = datetime(2026, 6, 1, tzinfo=UTC)
    july = datetime(2026, 7, 1, tzinfo=UTC)
    windows = Schedule.model_validate({"window": {"from": "dusk", "to": "dawn"}})
    assert occurrences(windows, TROMSO, june, july) == []
    lights = Schedule.model_validate({"at": ["sunset", "12:00"]})
    got = occurrences(lights, TROMSO, june, july)
    assert len(got) == 30, "the clock time still fires every day; sunset never does"


def test_polar_night_has_no_sunrise_but_has_civil_dawn() -> None:
    day = date(2026, 12, 21)
    assert sun_time(SunEvent.SUNRISE, day, TROMSO) is None
    assert sun_time(SunEvent.DAWN, day, TROMSO) is not None
    daylight = Schedule.model_validate({"window": {"from": "sunrise", "to": "sunset"}})
    start = datetime(2026, 12, 10, tzinfo=UTC)
    assert occurrences(daylight, TROMSO, start, start + timedelta(days=20)) == []


def test_first_dusk_after_midnight_sun() -> None:
    schedule = Schedule.model_validate({"window": {"from": "dusk", "to": "dawn"}})
    got = next_occurrences(schedule, TROMSO, datetime(2026, 6, 1, tzinfo=UTC), 3)
    assert len(got) == 3
    first = got[0].start.astimezone(TROMSO.zone)
    assert date(2026, 7, 20) < first.date() < date(2026, 8, 31)
    assert all(o.end is not None and o.end > o.start for o in got)
    assert all(a.end is not None and a.end <= b.start for a, b in itertools.pairwise(got))
