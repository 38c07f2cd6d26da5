"""PURE: schedules to concrete occurrences, in the site's time zone, DST-correct.

Given a :class:`~scheduler.tour.schedule.Schedule`, a
:class:`~scheduler.tour.schedule.Place` and two instants, :func:`occurrences` lists
what happens between them. It reads no clock: the caller passes every instant.

Occurrences are aware datetimes **in UTC** so that ``end - start`` is the real elapsed
time (Python subtracts two datetimes of the same zone by wall clock, which is an hour
off across a DST change). Convert with ``.astimezone(place.zone)`` to show them.

How local times become instants (the rules the tests pin down):

- A wall-clock time that does not exist (the spring-forward gap) happens at the first
  valid instant after it, i.e. the transition itself: 02:30 on 2026-03-08 in
  America/New_York is 03:00 EDT; several times inside one gap happen once.
- A wall-clock time that happens twice (the autumn repeat hour) happens once, at its
  first happening (before the clocks go back): 01:30 on 2026-10-25 in Europe/London
  is 01:30 BST (00:30 UTC).
- A window of clock times crosses midnight when its end is not after its start on the
  wall clock (``22:00``-``06:00``, ``09:00``-``09:00``). One wholly inside the gap
  (``01:15``-``01:45`` in London) does not happen on the spring day.
- So cron, ``at`` and window edges are wall-clock: ``0 * * * *`` fires once for the
  doubled 01:00 hour and once for the skipped hour (at the transition). ``every``
  counts real elapsed time from its anchor, so ``every: 1h`` fires in both passes of
  the doubled hour and a 22:00-06:00 window lasts 9 h on the autumn night and 7 h on
  the spring night.
- Sun events are instants computed by astral (dawn and dusk are civil twilight);
  offsets add real elapsed time.
- Polar day and night: on a date when a sun event does not happen (no dusk at
  69.6 N in June), a trigger at it does not fire that date and a window that starts
  at it does not open; a window whose end event happens neither that date nor the
  next is skipped too. Nothing raises.
- ``days``, ``dates`` and ``except`` select by the local date on which a window starts
  (with a window) or a trigger fires (without one).
- One schedule's windows never overlap: should a sun-based window end after the next
  one starts, the two are merged into one.

Cron means what APScheduler 3.11's ``CronTrigger`` makes of it evaluated in UTC on
local wall-clock times (:mod:`scheduler.tour.cron` works the usual expressions out
itself): in a zone with DST, 3.11 returns the doubled hour's fire again and again (a
fire time before ``now``), and moves gap times by the size of the gap. Day-of-week
numbers follow crontab (0 or 7 = Sunday), not APScheduler 3's (0 = Monday). The
calendar as an APScheduler trigger is :class:`scheduler.tour.aptrigger.CalendarTrigger`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import UTC, date, datetime, time, timedelta
from functools import lru_cache
from zoneinfo import ZoneInfo

from astral import Observer
from astral import sun as astral_sun

from scheduler.tour.cron import check_cron, cron_walls
from scheduler.tour.schedule import DayTime, Place, Schedule, SunEvent

__all__ = [
    "HORIZON",
    "HORIZON_WITHOUT_CRON",
    "Occurrence",
    "active_at",
    "check_cron",
    "horizon",
    "local_instant",
    "next_occurrences",
    "occurrences",
    "previous_occurrence",
    "sun_time",
]

# How far next_occurrences / previous_occurrence look before giving up. A cron naming days
# of the month may be a leap day (``0 0 29 2 *``: 8 years apart around 2100); every other
# schedule repeats within a year (sun times, weekdays), and the start of ``dates`` is
# jumped to, so two years without an occurrence means none ever.
HORIZON = timedelta(days=366 * 8 + 2)
HORIZON_WITHOUT_CRON = timedelta(days=366 * 2)
# Largest distance between a local wall time and the instant of the same number in UTC
# that matters here: the biggest DST shift (2 h) plus slack.
_DST_SLACK = timedelta(hours=3)
_ONE_US = timedelta(microseconds=1)


@dataclass(frozen=True, slots=True)
class Occurrence:
    """One occurrence: a window (``end`` set) or a trigger instant (``end`` is None).

    ``start`` and ``end`` are aware datetimes in UTC; ``end > start`` for a window.
    """

    start: datetime
    end: datetime | None = None

    @property
    def duration(self) -> timedelta | None:
        """Real elapsed length of a window; None for a trigger."""
        return None if self.end is None else self.end - self.start

    def contains(self, instant: datetime) -> bool:
        """Whether a window is open at ``instant`` (``start <= instant < end``)."""
        return self.end is not None and self.start <= instant < self.end


# --- local times and sun times ------------------------------------------------------


def local_instant(wall: datetime, zone: ZoneInfo) -> datetime:
    """The UTC instant of naive local ``wall`` time, by the gap/repeat rules above."""
    first = wall.replace(tzinfo=zone, fold=0).astimezone(UTC)
    if first.astimezone(zone).replace(tzinfo=None) == wall:
        return first  # exists; fold=0 is the first of a repeated time
    # In a gap: fold=0 reads it with the offset before the change and fold=1 with the one
    # after, so the transition lies between those two readings. Find it to the second
    # (tzdata transitions fall on whole seconds).
    readings = sorted((first, wall.replace(tzinfo=zone, fold=1).astimezone(UTC)))
    lo, hi = math.floor(readings[0].timestamp()), math.ceil(readings[1].timestamp())
    before = _offset_at(lo, zone)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _offset_at(mid, zone) == before:
            lo = mid
        else:
            hi = mid
    return datetime.fromtimestamp(hi, UTC)


def _offset_at(timestamp: int, zone: ZoneInfo) -> timedelta | None:
    return datetime.fromtimestamp(timestamp, zone).utcoffset()


def _clock_instant(day: date, clock: time, zone: ZoneInfo) -> datetime:
    return local_instant(datetime.combine(day, clock), zone)


_SUN_FUNCTIONS: dict[SunEvent, Callable[..., datetime]] = {
    SunEvent.SUNRISE: astral_sun.sunrise,
    SunEvent.SUNSET: astral_sun.sunset,
    SunEvent.DAWN: astral_sun.dawn,
    SunEvent.DUSK: astral_sun.dusk,
}


@lru_cache(maxsize=8192)
def sun_time(event: SunEvent, day: date, place: Place) -> datetime | None:
    """The UTC instant of ``event`` on local date ``day`` at ``place``; None if it does
    not happen that date (polar day or night)."""
    observer = Observer(place.latitude, place.longitude, place.elevation or 0.0)
    compute = _SUN_FUNCTIONS[event]
    try:
        value = compute(observer, day, tzinfo=place.zone)
    except ValueError:  # astral: "the sun never reaches ... on this date"
        return None
    if value.date() != day:
        return None
    # Whole seconds: the model is good to a minute or so anyway, and plans that print and
    # compare to the second are easier to read and to repeat.
    return (value.astimezone(UTC) + timedelta(microseconds=500_000)).replace(microsecond=0)


def _day_time_instant(spec: DayTime, day: date, place: Place) -> datetime | None:
    if spec.clock is not None:
        return _clock_instant(day, spec.clock, place.zone)
    assert spec.sun is not None
    base = sun_time(spec.sun, day, place)
    return None if base is None else base + spec.offset


# --- selection and windows ----------------------------------------------------------


def _selected(schedule: Schedule, day: date) -> bool:
    if schedule.days is not None and all(d.number != day.weekday() for d in schedule.days):
        return False
    if schedule.dates is not None and day not in schedule.dates:
        return False
    return day not in schedule.exclude


def _local_date(instant: datetime, zone: ZoneInfo) -> date:
    return instant.astimezone(zone).date()


def _days(first: date, last: date) -> Iterable[date]:
    day = first
    while day <= last:
        yield day
        day += timedelta(days=1)


def _windows(schedule: Schedule, place: Place, start: datetime, end: datetime) -> list[Occurrence]:
    """Selected windows that end after ``start`` and begin before ``end``, merged."""
    window = schedule.window
    assert window is not None
    zone = place.zone
    # A window starts at most 6 h (sun offset) before its date and may last until the day
    # after next; three days back covers every window still open at ``start``.
    first_day = _local_date(start, zone) - timedelta(days=3)
    last_day = _local_date(end, zone) + timedelta(days=1)
    found: list[tuple[datetime, datetime]] = []
    for day in _days(first_day, last_day):
        opens = _day_time_instant(window.start, day, place)
        if opens is None or not _selected(schedule, _local_date(opens, zone)):
            continue
        closes = None
        if window.start.clock is not None and window.end.clock is not None:
            # Clock times cross midnight by the wall clock, not by instants: a window
            # inside the spring-forward gap opens and closes at the same instant, and
            # does not happen that day (it must not become one of nearly 24 hours).
            end_day = day + timedelta(days=1) if window.end.clock <= window.start.clock else day
            candidate = _day_time_instant(window.end, end_day, place)
            if candidate is not None and candidate > opens:
                closes = candidate
        else:
            for end_day in (day, day + timedelta(days=1)):
                candidate = _day_time_instant(window.end, end_day, place)
                if candidate is not None and candidate > opens:
                    closes = candidate
                    break
        if closes is None:
            continue
        if found and opens < found[-1][1]:
            found[-1] = (found[-1][0], max(closes, found[-1][1]))
        else:
            found.append((opens, closes))
    return [Occurrence(s, e) for s, e in found if e > start and s < end]


# --- triggers -----------------------------------------------------------------------


def _trigger_instants(
    schedule: Schedule, place: Place, start: datetime, end: datetime
) -> list[datetime]:
    """Trigger instants in ``[start, end)``, before any date selection."""
    zone = place.zone
    found: list[datetime] = []
    if schedule.cron is not None:
        first = start.astimezone(zone).replace(tzinfo=None) - _DST_SLACK
        last = end.astimezone(zone).replace(tzinfo=None) + _DST_SLACK
        found = [local_instant(w, zone) for w in cron_walls(schedule.cron, first, last)]
    elif schedule.at is not None:
        # A sun offset may move an event up to 6 h onto the day before or after.
        one = timedelta(days=1)
        for day in _days(_local_date(start, zone) - one, _local_date(end, zone) + one):
            for spec in schedule.at:
                instant = _day_time_instant(spec, day, place)
                if instant is not None:
                    found.append(instant)
    elif schedule.every is not None:
        found = _every(schedule, place, start, end)
    return sorted({t for t in found if start <= t < end})


def _every(schedule: Schedule, place: Place, start: datetime, end: datetime) -> list[datetime]:
    step = schedule.every
    assert step is not None
    zone = place.zone
    found: list[datetime] = []

    def grid(base: datetime, stop: datetime) -> None:
        k = max(0, -((base - start) // step))  # ceil, in exact integer arithmetic
        instant = base + k * step
        limit = min(stop, end)
        while instant < limit:
            found.append(instant)
            instant += step

    if schedule.window is not None and schedule.anchor is None:
        # The window's own start anchors the count; _windowed_triggers passes each window.
        grid(start, end)
        return found
    anchor = (schedule.anchor.clock if schedule.anchor else None) or time(0)
    for day in _days(_local_date(start, zone) - timedelta(days=1), _local_date(end, zone)):
        base = _clock_instant(day, anchor, zone)
        grid(base, _clock_instant(day + timedelta(days=1), anchor, zone))
    return found


def _windowed_triggers(
    schedule: Schedule, place: Place, start: datetime, end: datetime
) -> list[datetime]:
    found: list[datetime] = []
    for window in _windows(schedule, place, start, end):
        assert window.end is not None
        inside = _trigger_instants(schedule, place, window.start, window.end)
        found.extend(t for t in inside if start <= t < end)
    return sorted(set(found))


# --- the public functions -----------------------------------------------------------


def _check_aware(**instants: datetime) -> None:
    for name, value in instants.items():
        if value.tzinfo is None or value.utcoffset() is None:
            raise ValueError(f"{name} must be an aware datetime, got naive {value.isoformat()}")


def occurrences(
    schedule: Schedule, place: Place, start: datetime, end: datetime
) -> list[Occurrence]:
    """What ``schedule`` does at ``place`` between the instants ``start`` and ``end``.

    Window schedules: every selected window that is open at some instant of
    ``[start, end)``, i.e. the window already open at ``start`` (the engine's "what
    should be running now") and every window opening before ``end``; each whole, not
    clipped. Trigger schedules: every instant in ``[start, end)``, with ``end=None``.

    A date on which a sun event the schedule needs does not happen (polar day or
    night) has no occurrence for that event; nothing raises.

    Sorted by start, no two overlapping, in UTC; the same inputs give the same list.
    ``start`` and ``end`` must be aware; an empty list when ``end <= start``.
    """
    _check_aware(start=start, end=end)
    start, end = start.astimezone(UTC), end.astimezone(UTC)
    if end <= start:
        return []
    if schedule.kind == "window":
        return _windows(schedule, place, start, end)
    start, end = _clamp_to_dates(schedule, place, start, end)
    if end <= start:
        return []
    if schedule.window is not None:
        instants = _windowed_triggers(schedule, place, start, end)
    else:
        zone = place.zone
        instants = [
            t
            for t in _trigger_instants(schedule, place, start, end)
            if _selected(schedule, _local_date(t, zone))
        ]
    return [Occurrence(t) for t in instants]


def _clamp_to_dates(
    schedule: Schedule, place: Place, start: datetime, end: datetime
) -> tuple[datetime, datetime]:
    """Narrow a trigger scan to the days ``dates`` can select (with a day to spare for a
    window crossing midnight), so a dense cron is not walked through a year for nothing."""
    dates = schedule.dates
    if dates is None:
        return start, end
    if dates.first is not None:
        start = max(start, _clock_instant(dates.first - timedelta(days=1), time(0), place.zone))
    if dates.last is not None:
        end = min(end, _clock_instant(dates.last + timedelta(days=3), time(0), place.zone))
    return start, end


def _scan_start(schedule: Schedule, place: Place, after: datetime) -> datetime:
    """Skip the empty stretch before ``dates.from`` (nothing there can be selected)."""
    if schedule.dates is None or schedule.dates.first is None:
        return after
    first_day = schedule.dates.first - timedelta(days=1)
    return max(after, _clock_instant(first_day, time(0), place.zone))


def _past_last_date(schedule: Schedule, place: Place, instant: datetime) -> bool:
    if schedule.dates is None or schedule.dates.last is None:
        return False
    return _local_date(instant, place.zone) > schedule.dates.last + timedelta(days=2)


def next_occurrences(
    schedule: Schedule, place: Place, after: datetime, count: int
) -> list[Occurrence]:
    """The first ``count`` of ``occurrences(schedule, place, after, <forever>)``.

    That includes a window still open at ``after``. Looks at most :func:`horizon`
    ahead, so fewer than ``count`` (maybe none) come back for a schedule that ends
    (``dates.to``) or never fires (a short window with a sparse cron).
    """
    _check_aware(after=after)
    after = after.astimezone(UTC)
    if count <= 0:
        return []
    scan = _scan_start(schedule, place, after)
    limit = scan + horizon(schedule)
    found: list[Occurrence] = []
    cursor, stop = after, scan + timedelta(days=1)
    span = timedelta(days=1)
    while True:
        # Chunks split cleanly (a property test holds this): a window open at the cursor
        # was found in the chunk before, so only later starts are new.
        chunk = occurrences(schedule, place, cursor, stop)
        found.extend(o for o in chunk if not found or o.start > found[-1].start)
        if len(found) >= count:
            return found[:count]
        if stop >= limit or _past_last_date(schedule, place, stop):
            return found
        span *= 4
        cursor, stop = stop, min(stop + span, limit)


def horizon(schedule: Schedule) -> timedelta:
    """How far ahead (or back) a search for the next (or last) occurrence looks."""
    if schedule.cron is None:
        return HORIZON_WITHOUT_CRON
    _, _, day_of_month, month, _ = schedule.cron.split()
    # Only a cron that picks days of the month or months can be years apart.
    return HORIZON_WITHOUT_CRON if day_of_month == month == "*" else HORIZON


def previous_occurrence(schedule: Schedule, place: Place, before: datetime) -> Occurrence | None:
    """The last occurrence starting at or before ``before`` (within :func:`horizon`).

    For a job the engine missed (a restart at 03:01 after a 03:00 trigger), or the
    last window of a tour.
    """
    _check_aware(before=before)
    before = before.astimezone(UTC)
    dates = schedule.dates
    if (
        dates is not None
        and dates.first is not None
        and _local_date(before, place.zone) < dates.first - timedelta(days=1)
    ):
        return None
    if dates is not None and dates.last is not None:
        # Nothing is selected after dates.to: start looking back from there.
        last_start = _clock_instant(dates.last + timedelta(days=2), time(0), place.zone)
        before = min(before, last_start)
    span = timedelta(days=1)
    while True:
        window = occurrences(schedule, place, before - span, before + _ONE_US)
        found = [o for o in window if o.start <= before]
        if found:
            return found[-1]
        if span >= horizon(schedule):
            return None
        span = min(span * 4, horizon(schedule))


def active_at(schedule: Schedule, place: Place, instant: datetime) -> Occurrence | None:
    """The window open at ``instant`` (``start <= instant < end``), if any.

    Always None for a trigger schedule: a trigger is an instant and the job's length
    is its own (use :func:`previous_occurrence` and the job's length).
    """
    _check_aware(instant=instant)
    if schedule.kind != "window":
        return None
    for window in occurrences(schedule, place, instant, instant + _ONE_US):
        if window.contains(instant.astimezone(UTC)):
            return window
    return None
