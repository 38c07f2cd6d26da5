"""Wall-clock triggers: every occurrence of every tour and job becomes an APScheduler job.

The calendar (:mod:`scheduler.tour.calendar`) works out the occurrences (cron, windows,
sun times, exclusions, DST); this module turns the ones starting within the planning
horizon into ``DateTrigger`` jobs of one APScheduler 3 ``BackgroundScheduler``, whose
thread calls back into the engine at each start. The plan is derived state: rebuilt
from the definitions at start, on every change, and every hour as the horizon moves
on. Two interval jobs of the same scheduler poll the definitions for changes and
re-plan.

Misfires: a maintenance job (a trigger occurrence) that fires late by less than the
grace time runs once (APScheduler's ``misfire_grace_time``, with ``coalesce``); later
than that it is skipped and the skip is logged. A window (tour, relay hold) has no
grace limit: however late it fires, the engine joins the window where it stands.

:class:`ClockTriggers` keeps the same plan without APScheduler, for the engine's
fake-clock tests: the engine pulls due firings from it on each tick.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any, Protocol

from scheduler.tour.calendar import Occurrence, occurrences
from scheduler.tour.model import Bundle

log = logging.getLogger(__name__)

DEFAULT_HORIZON = timedelta(hours=36)
REPLAN_EVERY = timedelta(hours=1)
#: a lost lease (another engine took the bus) is noticed within this
LEASE_CHECK_S = 1.0
#: occurrences are handed to the engine this early: it compiles and queues the first
#: frames ahead, and the arbiter sends them at their due time, not the trigger's
FIRE_LEAD = timedelta(seconds=2)


@dataclass(frozen=True, slots=True)
class Firing:
    """One occurrence of one routine, due at ``occurrence.start``."""

    routine: str
    occurrence: Occurrence

    @property
    def key(self) -> str:
        return f"occ:{self.routine}@{self.occurrence.start.isoformat()}"

    @property
    def is_window(self) -> bool:
        return self.occurrence.end is not None


def upcoming(bundle: Bundle, after: datetime, horizon: timedelta = DEFAULT_HORIZON) -> list[Firing]:
    """Occurrences starting in ``(after, after + horizon]``, in time order.

    A window already open at ``after`` is not here: the engine joins it at start.
    """
    out: list[Firing] = []
    place = bundle.site.place
    for routine in bundle.routines():
        for occ in occurrences(routine.schedule, place, after, after + horizon):
            if occ.start > after:
                out.append(Firing(routine.name, occ))
    out.sort(key=lambda f: (f.occurrence.start, f.routine))
    return out


FireFn = Callable[[Firing], None]


class Triggers(Protocol):
    def plan(self, firings: Sequence[Firing]) -> None:
        """Replace the planned firings (those already fired are not repeated)."""
        ...

    def take_due(self, now: datetime) -> list[Firing]:
        """Firings due by ``now`` that the engine must pull (none with APScheduler)."""
        ...

    def next_due(self) -> datetime | None: ...

    def start(self) -> None: ...

    def shutdown(self) -> None: ...


class ClockTriggers:
    """The plan in memory; the engine pulls due firings (fake-clock tests)."""

    def __init__(self) -> None:
        self._planned: dict[str, Firing] = {}
        self._fired: set[str] = set()

    def plan(self, firings: Sequence[Firing]) -> None:
        self._planned = {f.key: f for f in firings if f.key not in self._fired}

    def take_due(self, now: datetime) -> list[Firing]:
        due = sorted(
            (f for f in self._planned.values() if f.occurrence.start <= now),
            key=lambda f: (f.occurrence.start, f.routine),
        )
        for firing in due:
            del self._planned[firing.key]
            self._fired.add(firing.key)
        return due

    def next_due(self) -> datetime | None:
        return min((f.occurrence.start for f in self._planned.values()), default=None)

    def planned(self) -> list[Firing]:
        return sorted(self._planned.values(), key=lambda f: (f.occurrence.start, f.routine))

    def start(self) -> None:
        pass

    def shutdown(self) -> None:
        pass


class APSchedulerTriggers:
    """The plan as APScheduler ``DateTrigger`` jobs, plus the poll and re-plan jobs."""

    def __init__(
        self,
        fire: FireFn,
        *,
        misfire_grace_s: float,
        poll: Callable[[], None],
        poll_s: float,
        replan: Callable[[], None],
        check_leases: Callable[[], None] | None = None,
    ) -> None:
        from apscheduler.events import EVENT_JOB_ERROR, EVENT_JOB_MISSED
        from apscheduler.executors.pool import ThreadPoolExecutor
        from apscheduler.schedulers.background import BackgroundScheduler
        from apscheduler.triggers.interval import IntervalTrigger

        self._fire = fire
        self._grace = misfire_grace_s
        self.scheduler = BackgroundScheduler(
            timezone=UTC,
            executors={"default": ThreadPoolExecutor(4)},
            job_defaults={"coalesce": True, "max_instances": 1},
        )
        self.scheduler.add_listener(self._missed, EVENT_JOB_MISSED)
        self.scheduler.add_listener(self._failed, EVENT_JOB_ERROR)
        housekeeping = [
            (poll, poll_s, "poll-definitions", "poll definitions for changes"),
            (replan, REPLAN_EVERY.total_seconds(), "replan", "extend the plan over the horizon"),
        ]
        if check_leases is not None:
            housekeeping.append(
                (
                    check_leases,
                    LEASE_CHECK_S,
                    "check-leases",
                    "check that this engine still holds its bus leases",
                )
            )
        for job, every_s, job_id, title in housekeeping:
            self.scheduler.add_job(
                job,
                IntervalTrigger(seconds=every_s),
                id=job_id,
                name=title,
                misfire_grace_time=None,
            )
        self._firings: dict[str, Firing] = {}

    def plan(self, firings: Sequence[Firing]) -> None:
        from apscheduler.triggers.date import DateTrigger

        wanted = {f.key: f for f in firings}
        for job in self.scheduler.get_jobs():
            if job.id.startswith("occ:") and job.id not in wanted:
                job.remove()
        for key, firing in wanted.items():
            if key in self._firings and self.scheduler.get_job(key) is not None:
                continue
            self.scheduler.add_job(
                self._fire,
                DateTrigger(run_date=firing.occurrence.start - FIRE_LEAD),
                args=[firing],
                id=key,
                name=f"{firing.routine} at {firing.occurrence.start.isoformat(timespec='seconds')}",
                # A window is joined however late; a trigger job only within the grace.
                misfire_grace_time=None if firing.is_window else max(1, round(self._grace)),
                replace_existing=True,
            )
        self._firings = wanted

    def jobs(self) -> list[Any]:
        return list(self.scheduler.get_jobs())

    def take_due(self, now: datetime) -> list[Firing]:
        return []

    def next_due(self) -> datetime | None:
        return None

    def start(self) -> None:
        self.scheduler.start()

    def shutdown(self) -> None:
        if self.scheduler.running:
            self.scheduler.shutdown(wait=False)

    def _missed(self, event: Any) -> None:
        firing = self._firings.get(event.job_id)
        what = firing.routine if firing else event.job_id
        log.warning(
            "skipped %s due at %s: missed by more than the misfire grace of %gs",
            what,
            event.scheduled_run_time.isoformat(timespec="seconds"),
            self._grace,
        )

    def _failed(self, event: Any) -> None:
        log.error("trigger %s failed: %s", event.job_id, event.exception)
