"""PURE: where a running occurrence stands at an instant, and the plan from there on.

The engine asks this after a restart (23:10 into a 22:00-06:00 tour) and when a
manual override or a maintenance job hands a camera back. The answer is the step that
should be running now and the next step to start; the engine waits for that step's
start rather than restarting the tour or replaying what it missed, and plays
``remainder``, the camera's commands from that step on. The plan is recompiled from
the same seed, so the remainder is exactly what would have run. Where a camera stands
is :func:`scheduler.tour.track.position`, the same algorithm the engine's runners use.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from scheduler.errors import TourError
from scheduler.tour.calendar import Occurrence
from scheduler.tour.compiler import FrameSchedule, StepSpan, compile_occurrence, resolve_cameras
from scheduler.tour.model import Routine, Site
from scheduler.tour.track import Track, position, split

__all__ = ["ResumePoint", "resume", "resume_all"]


@dataclass(frozen=True)
class ResumePoint:
    """One camera's place in an occurrence at ``instant``.

    ``running`` is the step that should be running (None in a stagger lead-in or once
    the camera is done); ``next`` the next step to start and ``next_due`` when (None:
    nothing left); ``remainder`` the camera's commands from ``next`` on, with offsets
    still counted from the occurrence start.
    """

    camera: str
    instant: datetime
    running: StepSpan | None
    next: StepSpan | None
    next_due: datetime | None
    remainder: FrameSchedule

    @property
    def wait_s(self) -> float | None:
        """Seconds from ``instant`` until the next step is due."""
        if self.next_due is None:
            return None
        return max(0.0, (self.next_due - self.instant).total_seconds())


def resume(
    site: Site,
    routine: Routine,
    occurrence: Occurrence,
    instant: datetime,
    *,
    camera: str,
    seed: int | None = None,
) -> ResumePoint:
    """Where ``camera`` stands in ``occurrence`` of ``routine`` at ``instant``."""
    plan = compile_occurrence(site, routine, occurrence, seed=seed)
    return _point(plan, camera, instant)


def resume_all(
    site: Site,
    routine: Routine,
    occurrence: Occurrence,
    instant: datetime,
    *,
    seed: int | None = None,
) -> dict[str, ResumePoint]:
    """:func:`resume` for every camera of the routine, compiling once."""
    plan = compile_occurrence(site, routine, occurrence, seed=seed)
    return {name: _point(plan, name, instant) for name in resolve_cameras(site, routine)}


def _point(plan: FrameSchedule, camera: str, instant: datetime) -> ResumePoint:
    if instant.tzinfo is None:
        raise TourError(f"resume needs an aware instant, got {instant.isoformat()}")
    instant = instant.astimezone(UTC)
    track: Track | None = split(plan).get(camera)
    if track is None:
        empty = plan.with_rows((), ())
        return ResumePoint(camera, instant, None, None, None, empty)
    at = position(track, (instant - plan.start).total_seconds())
    running = None if at.running is None else track.span(at.running)
    if at.next is None:
        empty = plan.with_rows((), ())
        return ResumePoint(camera, instant, running, None, None, empty)
    first = track.span(at.next)
    remainder = plan.with_rows(track.events[at.event :], track.spans[at.next :])
    due = plan.start + timedelta(milliseconds=round(first.start_s * 1000))
    return ResumePoint(camera, instant, running, first, due, remainder)
