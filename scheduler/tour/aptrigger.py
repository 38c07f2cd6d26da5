"""The calendar as an APScheduler 3 trigger (a module of its own: importing APScheduler
costs a command that only reads tours 0.08 s, asyncio and ssl among it)."""

from __future__ import annotations

from datetime import datetime, timedelta

from apscheduler.triggers.base import BaseTrigger

from scheduler.tour.calendar import next_occurrences
from scheduler.tour.schedule import Place, Schedule

__all__ = ["CalendarTrigger"]

_ONE_US = timedelta(microseconds=1)


class CalendarTrigger(BaseTrigger):  # type: ignore[misc]  # APScheduler ships no types
    """An APScheduler 3 trigger that fires at a schedule's occurrence starts.

    Use it rather than ``CronTrigger(timezone=...)`` so that the engine fires exactly
    when :func:`occurrences` says (3.11's CronTrigger repeats the doubled hour's fire).
    A window already open at ``now`` is not a fire: the engine resumes it from
    :func:`active_at`. Pure, as APScheduler's triggers are: it is given ``now``.
    """

    def __init__(self, schedule: Schedule, place: Place) -> None:
        self.schedule, self.place = schedule, place

    def get_next_fire_time(
        self, previous_fire_time: datetime | None, now: datetime
    ) -> datetime | None:
        after = now if previous_fire_time is None else max(now, previous_fire_time + _ONE_US)
        for occ in next_occurrences(self.schedule, self.place, after, 2):
            if occ.start >= after:
                return occ.start
        return None

    def __str__(self) -> str:
        return f"calendar[{self.schedule.describe()} in {self.place.timezone}]"

    def __repr__(self) -> str:
        return f"<CalendarTrigger ({self.schedule.describe()!r}, {self.place.timezone!r})>"
