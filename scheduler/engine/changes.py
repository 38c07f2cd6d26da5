"""PURE: what a change of definitions touches, routine by routine.

``Engine.reload`` reads the definitions again, then asks :func:`definition_changes`
which tours, jobs and alarms changed (appeared, went or differ) and which routines
must be planned again: the changed ones, those with nothing running (a window may have
opened for them), and every one that drives a camera of a bus being reopened
(:mod:`scheduler.engine.topology`). The engine compiles those off its lock and swaps
them in under it.
"""

from __future__ import annotations

from collections.abc import Set
from dataclasses import dataclass

from scheduler.tour.model import Bundle, Routine


def routine_in(bundle: Bundle, name: str) -> Routine | None:
    """The tour or job called ``name`` in ``bundle``, or None."""
    return bundle.tours.get(name) or bundle.jobs.get(name)


@dataclass(frozen=True)
class DefinitionChanges:
    """Names changed between two bundles, and the routines to plan again."""

    #: tours, jobs and alarms that appeared, went or differ, sorted
    changed: tuple[str, ...] = ()
    #: names to plan again: every changed one, and the new bundle's routines that run
    #: nothing now or drive a camera of a bus being reopened
    again: frozenset[str] = frozenset()


def definition_changes(
    old: Bundle, new: Bundle, *, live: Set[str], touched: Set[str]
) -> DefinitionChanges:
    """What going from ``old`` to ``new`` changes, with ``live`` the routines that run
    now and ``touched`` the buses being reopened."""
    alarms = new.alarms.keys() | old.alarms.keys()
    changed = sorted(
        {r.name for r in new.routines() if routine_in(old, r.name) != r}
        | {r.name for r in old.routines() if routine_in(new, r.name) is None}
        | {n for n in alarms if new.alarms.get(n) != old.alarms.get(n)}
    )
    on_touched = {name for name, camera in new.site.cameras.items() if camera.bus in touched}
    again = set(changed) | {r.name for r in new.routines() if r.name not in live}
    again |= {r.name for r in new.routines() if on_touched & set(new.cameras_of(r))}
    return DefinitionChanges(tuple(changed), frozenset(again))
