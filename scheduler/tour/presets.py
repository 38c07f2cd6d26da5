"""The presets each camera's routines go to, for a console that offers them as buttons.

A camera's presets are those its tours' and maintenance jobs' ``goto`` steps name, the
preset a routine ends at (``end: 7``; ``end: home`` is the camera's home, which a
console offers anyway), and those the alarms send it to: ``home`` and ``wash`` as the
camera declares them, each number once, in order. A reference the camera cannot
resolve (no ``wash_preset``) names none: the compiler refuses such a routine anyway.
"""

from __future__ import annotations

from collections.abc import Iterable

from scheduler.tour.model import Bundle, Camera, GotoStep, StepRoutine


def camera_presets(bundle: Bundle) -> dict[str, list[int]]:
    """Each camera of ``bundle``'s site by name: the presets its routines go to."""
    used: dict[str, set[int]] = {name: set() for name in bundle.site.cameras}
    for routine in bundle.routines():
        if not isinstance(routine, StepRoutine):
            continue  # a relay job goes nowhere
        refs: list[int | str] = [s.goto for s in routine.steps if isinstance(s, GotoStep)]
        if isinstance(routine.end, int):
            refs.append(routine.end)
        for name in bundle.cameras_of(routine):
            used[name].update(_resolved(bundle.site.cameras[name], refs))
    for alarm in bundle.alarms.values():
        for name in bundle.cameras_of(alarm):
            ref = alarm.preset_for(name)
            if ref is not None:
                used[name].update(_resolved(bundle.site.cameras[name], [ref]))
    return {name: sorted(numbers) for name, numbers in used.items()}


def _resolved(camera: Camera, refs: Iterable[int | str]) -> Iterable[int]:
    for ref in refs:
        number = (
            ref if isinstance(ref, int) else (camera.home if ref == "home" else camera.wash_preset)
        )
        if number is not None:
            yield number
