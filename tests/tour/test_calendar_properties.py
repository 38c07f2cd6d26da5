"""Properties every schedule keeps, in zones with and without DST and near the poles."""

from __future__ import annotations

import itertools
from datetime import UTC, date, datetime, timedelta
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scheduler.tour.calendar import active_at, next_occurrences, occurrences
from scheduler.tour.schedule import Place, Schedule, parse_day_time

PLACES = [
    Place(timezone="Europe/London", latitude=51.5074, longitude=-0.1278),
    Place(timezone="America/New_York", latitude=40.7128, longitude=-74.006),
    Place(timezone="Australia/Sydney", latitude=-33.8688, longitude=151.2093),
    Place(timezone="Australia/Lord_Howe", latitude=-31.55, longitude=159.08),
    Place(timezone="Asia/Kolkata", latitude=22.57, longitude=88.36),
    Place(timezone="Europe/Oslo", latitude=69.6492, longitude=18.9553),  # Tromsø
]
# Days around the 2026 DST changes of those zones, so that they are often hit.
NEAR = [
    datetime(2026, 3, 8, tzinfo=UTC),
    datetime(2026, 3, 28, tzinfo=UTC),
    datetime(2026, 4, 4, tzinfo=UTC),
    datetime(2026, 10, 3, tzinfo=UTC),
    datetime(2026, 10, 24, tzinfo=UTC),
    datetime(2026, 10, 31, tzinfo=UTC),
    datetime(2026, 6, 20, tzinfo=UTC),
    datetime(2026, 12, 20, tzinfo=UTC),
]
WEEKDAYS = ["mon", "tue", "wed", "thu", "fri", "sat", "sun"]

clock_times = st.builds(
    lambda h, m: f"{h:02d}:{m:02d}", st.integers(0, 23), st.sampled_from([0, 1, 15, 30, 59])
)
sun_times = st.builds(
    lambda event, minutes: event + (f"{minutes:+d}m" if minutes else ""),
    st.sampled_from(["sunrise", "sunset", "dawn", "dusk"]),
    st.integers(-180, 180),
)
day_times = st.one_of(clock_times, sun_times)


def _has_length(window: dict[str, str]) -> bool:
    """Ends that differ, or 00:00 to 00:00 (a whole day): the windows a file may hold."""
    start, end = parse_day_time(window["from"]), parse_day_time(window["to"])
    return start != end or start == parse_day_time("00:00")


windows = st.one_of(
    st.fixed_dictionaries({"from": day_times, "to": day_times}).filter(_has_length),
    st.just({"from": "00:00", "to": "00:00"}),
)
dates_2026 = st.dates(min_value=date(2026, 1, 1), max_value=date(2026, 12, 31))


@st.composite
def filters(draw: st.DrawFn) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if draw(st.booleans()):
        out["days"] = draw(st.lists(st.sampled_from(WEEKDAYS), min_size=1, unique=True))
    if draw(st.booleans()):
        out["except"] = [d.isoformat() for d in draw(st.lists(dates_2026, max_size=8))]
    if draw(st.integers(0, 3)) == 0:
        first = draw(dates_2026)
        out["dates"] = {"from": first.isoformat(), "to": (first + timedelta(days=40)).isoformat()}
    return out


triggers = st.one_of(
    st.fixed_dictionaries(
        {
            "cron": st.sampled_from(
                [
                    "0 * * * *",
                    "*/15 * * * *",
                    "30 1 * * *",
                    "30 2 * * *",
                    "0 3 * * 1-5",
                    "5,35 22-23 * * *",
                    "0 0 1 * *",
                    "*/20 1-2 * * 0",
                ]
            )
        }
    ),
    st.fixed_dictionaries({"every": st.sampled_from(["90s", "15m", "45m", "1h", "7h", "24h"])}),
    st.fixed_dictionaries(
        {"every": st.sampled_from(["10m", "1h"]), "anchor": clock_times},
    ),
    st.fixed_dictionaries({"at": st.lists(day_times, min_size=1, max_size=3)}),
)


@st.composite
def schedules(draw: st.DrawFn) -> Schedule:
    kind = draw(st.sampled_from(["window", "trigger", "windowed trigger"]))
    data: dict[str, Any] = draw(filters())
    if kind != "trigger":
        data["window"] = draw(windows)
    if kind != "window":
        data |= draw(triggers)
    return Schedule.model_validate(data)


starts = st.builds(
    lambda base, minutes: base + timedelta(minutes=minutes),
    st.sampled_from(NEAR),
    st.integers(-3 * 1440, 3 * 1440),
)
spans = st.builds(lambda m: timedelta(minutes=m), st.integers(1, 4 * 1440))
places = st.sampled_from(PLACES)

FAST = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FAST
@given(schedules(), places, starts, spans)
def test_sorted_disjoint_inside_and_deterministic(
    schedule: Schedule, place: Place, start: datetime, span: timedelta
) -> None:
    end = start + span
    got = occurrences(schedule, place, start, end)
    assert got == occurrences(schedule, place, start, end), "deterministic"
    for occ in got:
        assert occ.start.tzinfo is UTC
        if schedule.kind == "window":
            assert occ.end is not None and occ.end > occ.start, "every window has a length"
            assert occ.end > start and occ.start < end, "open at some instant of the range"
        else:
            assert occ.end is None
            assert start <= occ.start < end, "triggers inside [start, end)"
    for a, b in itertools.pairwise(got):
        assert a.start < b.start, "sorted, no duplicates"
        if a.end is not None:
            assert a.end <= b.start, "no two windows of one schedule overlap"


@FAST
@given(schedules(), places, starts, spans)
def test_filters_hold(schedule: Schedule, place: Place, start: datetime, span: timedelta) -> None:
    got = occurrences(schedule, place, start, start + span)
    if schedule.window is not None and schedule.kind == "trigger":
        # The trigger fires inside the window schedule's windows; filters pick those.
        frame = Schedule.model_validate(
            schedule.model_dump(by_alias=True, exclude={"cron", "every", "anchor", "at"})
        )
        opened = occurrences(frame, place, start, start + span)
        for occ in got:
            assert any(w.contains(occ.start) for w in opened)
        return
    for occ in got:
        day = occ.start.astimezone(place.zone).date()
        assert day not in schedule.exclude
        if schedule.days is not None:
            assert WEEKDAYS[day.weekday()] in [d.value for d in schedule.days]
        if schedule.dates is not None:
            assert day in schedule.dates


@FAST
@given(schedules(), places, starts, spans, spans)
def test_ranges_split_cleanly(
    schedule: Schedule, place: Place, start: datetime, first: timedelta, second: timedelta
) -> None:
    middle, end = start + first, start + first + second
    whole = occurrences(schedule, place, start, end)
    parts = occurrences(schedule, place, start, middle) + occurrences(schedule, place, middle, end)
    merged = sorted(set(parts), key=lambda o: o.start)
    assert merged == whole


@FAST
@given(schedules(), places, starts, st.integers(1, 6))
def test_next_occurrences_agree_with_occurrences(
    schedule: Schedule, place: Place, after: datetime, count: int
) -> None:
    got = next_occurrences(schedule, place, after, count)
    assert len(got) <= count
    if got:
        # The first may be a window already open at ``after`` (its start is before it).
        until = max(after, got[-1].start) + timedelta(seconds=1)
        assert got == occurrences(schedule, place, after, until)
    if len(got) < count:
        # Nothing more within the next year (the horizon is longer still).
        later = after + timedelta(days=366)
        assert occurrences(schedule, place, after, later) == [o for o in got if o.start < later]


@FAST
@given(schedules(), places, starts)
def test_active_at_is_the_window_containing_the_instant(
    schedule: Schedule, place: Place, instant: datetime
) -> None:
    got = active_at(schedule, place, instant)
    if schedule.kind == "trigger":
        assert got is None
        return
    around = occurrences(schedule, place, instant - timedelta(days=3), instant + timedelta(days=1))
    containing = [w for w in around if w.contains(instant)]
    assert containing == ([got] if got else [])


@FAST
@given(schedules())
def test_dump_reads_back(schedule: Schedule) -> None:
    dumped = schedule.model_dump(mode="json", by_alias=True, exclude_none=True)
    assert Schedule.model_validate(dumped) == schedule
