"""PURE: what an engine joins when it starts or reloads, and what a late trigger runs.

The calendar says what should be running at a wall-clock instant; these rules say what
the engine does about it (they take ``now`` and what the run records say, and read no
clock or database themselves):

* a window open now is joined where it stands (the runner continues at its next step);
* a trigger job whose last occurrence is still running is joined where it stands;
* one that finished unrun less than the misfire grace ago runs once, from now;
* one missed by more than the grace (within the last day) is skipped, and said so;
* a trigger that fires late runs from now within the grace and is skipped past it; a
  window that fires after its close runs nothing.

Each answer is a :class:`Join` (to compile and install) or a :class:`Skip` (to log).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import datetime

from scheduler.tour.calendar import Occurrence, active_at, previous_occurrence
from scheduler.tour.compiler import FrameSchedule, compile_occurrence
from scheduler.tour.model import Bundle, Routine

__all__ = ["ON_TIME_S", "Join", "Skip", "firing", "joins"]

#: a trigger this late or less runs as planned, later once from now; a runner given its
#: camera this soon after its first command starts from the top
ON_TIME_S = 0.5
#: a trigger job missed longer ago than this is not worth a word at start
_QUIET_AFTER_S = 86400.0


@dataclass(frozen=True)
class Join:
    """Play ``occurrence`` of ``routine``: from now (``now``), or where it stands.
    ``plan`` is its whole compile when the decision needed it (a trigger job)."""

    routine: Routine
    occurrence: Occurrence
    plan: FrameSchedule | None = None
    now: bool = False
    why: str = ""


@dataclass(frozen=True)
class Skip:
    """Not run; ``why`` says so for the log (``loud``: a warning, else information)."""

    routine: Routine
    why: str
    loud: bool = False


def _missed(routine: Routine, start: datetime, late_s: float, grace_s: float) -> str:
    return (
        f"skipped {routine.name} due at {start.isoformat(timespec='seconds')}: missed by "
        f"{late_s:.0f} s, more than the misfire grace of {grace_s:g} s"
    )


def joins(
    bundle: Bundle,
    wall: datetime,
    *,
    ran_since: Callable[[str, datetime], bool],
    grace_s: float,
    only: Iterable[str] | None = None,
) -> list[Join | Skip]:
    """What runs at ``wall`` (see the module docstring); ``only``: just these routines.
    ``ran_since(name, start)`` says whether a run of ``name`` started since ``start``."""
    site = bundle.site
    wanted = None if only is None else set(only)
    out: list[Join | Skip] = []
    for routine in bundle.routines():
        if wanted is not None and routine.name not in wanted:
            continue
        schedule = routine.schedule
        if schedule.kind == "window":
            occ = active_at(schedule, site.place, wall)
            if occ is not None:
                out.append(Join(routine, occ))
            continue
        prev = previous_occurrence(schedule, site.place, wall)
        if prev is None:
            continue
        plan = compile_occurrence(site, routine, prev)
        missed_by = (wall - prev.start).total_seconds()
        ran = ran_since(routine.name, prev.start)
        if not ran and missed_by <= grace_s and plan.end <= wall:
            why = f"{routine.name} was missed {missed_by:.0f} s ago: running it once now"
            out.append(Join(routine, prev, plan, now=True, why=why))
        elif plan.end > wall:
            out.append(Join(routine, prev, plan))
        elif not ran and missed_by <= _QUIET_AFTER_S:
            out.append(Skip(routine, _missed(routine, prev.start, missed_by, grace_s)))
    return out


def firing(
    routine: Routine, occurrence: Occurrence, *, is_window: bool, wall: datetime, grace_s: float
) -> Join | Skip:
    """What a trigger of ``occurrence`` that comes round at ``wall`` runs."""
    late = (wall - occurrence.start).total_seconds()
    if is_window:
        if occurrence.end is not None and wall >= occurrence.end:
            why = (
                f"window of {routine.name} at {occurrence.start.isoformat()} fired after it closed"
            )
            return Skip(routine, why, loud=True)
        return Join(routine, occurrence)
    if late > grace_s:
        return Skip(routine, _missed(routine, occurrence.start, late, grace_s), loud=True)
    if late > ON_TIME_S:
        why = f"{routine.name} fired {late:.1f} s late: running it once now"
        return Join(routine, occurrence, now=True, why=why)
    return Join(routine, occurrence)
