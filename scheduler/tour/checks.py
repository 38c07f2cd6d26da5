"""PURE: the rules that span definitions: references, relay limits, overlaps, bus load.

Schema rules (ranges, shapes) live in the models; this module checks what one model
cannot see alone. Each problem names a path in the files' tree, so the loader can
point at the line.

Static (no calendar):
  - a site's buses are on ports of their own;
  - a site's cameras sit on buses it has, one camera per address and bus;
  - a routine's cameras exist (the nearest name is suggested); ``home`` / ``wash``
    presets, relay outputs and the end position exist on every camera it drives;
  - a relay step or a relay schedule's ``for`` is within the site's on-time limit;
  - an alarm's cameras exist, its per-camera presets name only those cameras, the
    ``home`` / ``wash`` preset it goes to exists on each, and its hold is within the
    site's ``alarm_hold_limit``.

Over ``[now, now + horizon)`` (the calendar):
  - two tours, or two maintenance jobs, on one camera at the same priority must not
    overlap (tour < maintenance, so a job over a tour is the normal case);
  - a relay schedule's window is within the on-time limit of its output;
  - no tour or job switches an output that a relay schedule holds on at the time;
  - each bus's busiest second is within what its line carries (``load_horizon``),
    bounded by rounds and spans and counted only where the bound is over
    (:mod:`scheduler.tour.capacity`).
"""

from __future__ import annotations

from bisect import bisect_left
from collections import defaultdict
from collections.abc import Collection
from datetime import UTC, datetime, timedelta
from itertools import compress, islice, repeat
from operator import eq, itemgetter, lt
from zoneinfo import ZoneInfo

from scheduler.tour.calendar import Occurrence, occurrences
from scheduler.tour.capacity import bus_peaks
from scheduler.tour.compiler import camera_extents, shortest_timed_step
from scheduler.tour.fields import format_duration, ms, suggest
from scheduler.tour.model import (
    DEFAULT_RELAY_LIMITS,
    Alarm,
    AutopanStep,
    AuxStep,
    Bundle,
    Camera,
    GotoStep,
    LightsStep,
    MoveStep,
    PatrolStep,
    RelayJob,
    Routine,
    Site,
    Step,
    StepRoutine,
    WashStep,
    WiperStep,
    section_of,
)
from scheduler.tour.problems import Path, Problem
from scheduler.tour.schedule import Schedule

__all__ = [
    "DEFAULT_HORIZON",
    "DEFAULT_LOAD_HORIZON",
    "check_alarm",
    "check_bundle",
    "check_calendar",
    "check_camera_names",
    "check_routine",
    "check_site",
]

DEFAULT_HORIZON = timedelta(days=14)
# One day from `now` holds a whole night and a whole day. The load is bounded per run
# and counted only where the bound is over (scheduler.tour.capacity), so the horizon
# no longer sets the cost.
DEFAULT_LOAD_HORIZON = timedelta(days=1)


def check_bundle(
    bundle: Bundle,
    *,
    now: datetime | None = None,
    horizon: timedelta = DEFAULT_HORIZON,
    load_horizon: timedelta = DEFAULT_LOAD_HORIZON,
    elsewhere: Collection[str] = frozenset(),
) -> list[Problem]:
    """Every problem of a bundle; the calendar checks only with ``now`` and only when
    the static checks pass (a plan cannot be compiled against a missing camera).

    ``elsewhere`` are camera names a second, refused site defines: that site is the
    one error, so routines naming its cameras are not also reported for each.
    """
    problems = check_site(bundle.site)
    for routine in bundle.routines():
        problems.extend(check_routine(bundle.site, routine, elsewhere=elsewhere))
    for alarm in bundle.alarms.values():
        problems.extend(check_alarm(bundle.site, alarm, elsewhere=elsewhere))
    if now is not None and not problems:
        problems.extend(
            check_calendar(bundle, now, horizon=horizon, load_horizon=min(load_horizon, horizon))
        )
    return problems


# --- static --------------------------------------------------------------------------


def check_site(site: Site) -> list[Problem]:
    problems: list[Problem] = []
    buses = list(site.buses)
    ports: dict[str, str] = {}
    for name, bus in site.buses.items():
        first = ports.setdefault(bus.port, name)
        if first != name:
            # Two buses on one port would be two writers on one line, each pacing and
            # ordering frames unaware of the other's.
            problems.append(
                Problem(
                    ("site", "buses", name, "port"),
                    f"port {bus.port} is already bus {first}'s; a line has one bus "
                    "(put the cameras of both on one)",
                )
            )
    taken: dict[tuple[str, int], str] = {}
    for name, camera in site.cameras.items():
        here: Path = ("site", "cameras", name)
        if camera.bus is None:
            problems.append(
                Problem(here, f"bus: required, the site has several buses ({', '.join(buses)})")
            )
            continue
        if camera.bus not in site.buses:
            problems.append(
                Problem((*here, "bus"), f"no bus {camera.bus!r}{_or_list(camera.bus, buses)}")
            )
            continue
        slot = (camera.bus, camera.address)
        if slot in taken:
            problems.append(
                Problem(
                    (*here, "address"),
                    f"address {camera.address} on bus {camera.bus} is already camera {taken[slot]}",
                )
            )
        else:
            taken[slot] = name
    if "all" in site.cameras:
        problems.append(
            Problem(("site", "cameras", "all"), "'all' means every camera; name it otherwise", True)
        )
    homeless = [name for name, camera in site.cameras.items() if camera.home is None]
    if site.defaults.on_pause == "home" and homeless:
        # A pause would leave these where they are, unlike every other camera: say so
        # now rather than at the pause.
        shown = ", ".join(homeless[:5]) + (", ..." if len(homeless) > 5 else "")
        one = len(homeless) == 1
        problems.append(
            Problem(
                ("site", "defaults", "on_pause"),
                f"on_pause: home, but camera{'' if one else 's'} {shown} "
                f"{'has' if one else 'have'} no home preset; give "
                f"{'it' if one else 'them'} home: or set on_pause: stay",
            )
        )
    outputs = {aux for camera in site.cameras.values() for aux in camera.aux}
    for key in site.defaults.relay_limits:
        if key in DEFAULT_RELAY_LIMITS or key in outputs:
            continue
        problems.append(
            Problem(
                ("site", "defaults", "relay_limits", key),
                f"no camera has an output called {key!r}{_or_list(key, sorted(outputs))}",
                at_key=True,
            )
        )
    return problems


def _or_list(word: str, choices: list[str]) -> str:
    tip = suggest(word, choices)
    return tip or (f"; the site has {', '.join(choices)}" if choices else "")


def _outputs(camera: Camera) -> str:
    if not camera.aux:
        return "no aux outputs"
    return ", ".join(f"{name} {number}" for name, number in camera.aux.items())


def _no_output(ref: int | str, camera: Camera) -> str:
    """A template for a camera without output ``ref``: what it has, the nearest name."""
    # Output names are short words that share letters: at difflib's usual 0.6,
    # "floodlight" would suggest "lights" (0.62); "floodlite" (0.84) and "lites" (0.73)
    # are the misspellings worth a suggestion.
    tip = suggest(ref, list(camera.aux), cutoff=0.7) if isinstance(ref, str) else ""
    return f"{{who}} {{has}} no {ref!r} output; {{they}} {{has}} {_outputs(camera)}{tip}"


class _Grouped:
    """Problems that differ only by camera, gathered into one line per path.

    Templates name the cameras ``{who}``, with ``{has}`` and ``{they}`` agreeing
    ("camera gate has", "cameras gate and yard have ... they have").
    """

    def __init__(self) -> None:
        self._rows: dict[tuple[Path, str], list[str]] = {}

    def add(self, path: Path, template: str, camera: str) -> None:
        self._rows.setdefault((path, template), []).append(camera)

    def problems(self) -> list[Problem]:
        out: list[Problem] = []
        for (path, template), cameras in self._rows.items():
            if len(cameras) == 1:
                words = {"who": f"camera {cameras[0]}", "has": "has", "they": "it"}
            else:
                who = f"cameras {', '.join(cameras[:-1])} and {cameras[-1]}"
                words = {"who": who, "has": "have", "they": "they"}
            out.append(Problem(path, template.format(**words)))
        return out


def check_camera_names(
    site: Site, base: Path, cameras: object, *, elsewhere: Collection[str] = frozenset()
) -> tuple[list[str], list[Problem]]:
    """The cameras of ``cameras`` (a CameraSet, or raw YAML data) that the site has, and
    a problem for each it lacks, with the nearest name suggested; names in
    ``elsewhere`` (a refused second site's cameras) are left out without a problem."""
    if cameras == "all":
        return list(site.cameras), []
    listed = [cameras] if isinstance(cameras, str) else cameras
    if not isinstance(listed, list | tuple):
        return [], []
    names: list[str] = []
    problems: list[Problem] = []
    for index, name in enumerate(listed):
        if not isinstance(name, str):
            continue
        if name in site.cameras:
            names.append(name)
            continue
        if name in elsewhere:
            continue
        problems.append(
            Problem(
                (*base, "cameras", index),
                f"no camera {name!r} on site {site.name}{_or_list(name, list(site.cameras))}",
            )
        )
    return names, problems


def check_routine(
    site: Site, routine: Routine, *, elsewhere: Collection[str] = frozenset()
) -> list[Problem]:
    section = section_of(routine)
    base: Path = (section, routine.name)
    names, problems = check_camera_names(site, base, routine.cameras, elsewhere=elsewhere)
    grouped = _Grouped()
    if isinstance(routine, RelayJob):
        _check_relay_job(site, routine, names, base=base, grouped=grouped, problems=problems)
    else:
        _check_steps(site, routine, names, base=base, grouped=grouped, problems=problems)
    return problems + grouped.problems()


def check_alarm(
    site: Site, alarm: Alarm, *, elsewhere: Collection[str] = frozenset()
) -> list[Problem]:
    """An alarm against the site: its cameras, the presets it sends them to, its hold."""
    base: Path = ("alarms", alarm.name)
    names, problems = check_camera_names(site, base, alarm.cameras, elsewhere=elsewhere)
    grouped = _Grouped()
    if isinstance(alarm.goto, dict):
        for camera in alarm.goto:
            if camera not in names and camera not in elsewhere:
                known = camera in site.cameras
                problems.append(
                    Problem(
                        (*base, "goto", camera),
                        f"camera {camera!r} is not one of this alarm's cameras "
                        f"({', '.join(names) or 'none'})"
                        if known
                        else f"no camera {camera!r} on site {site.name}"
                        f"{_or_list(camera, list(site.cameras))}",
                        at_key=True,
                    )
                )
        for camera in names:
            if camera not in alarm.goto:
                grouped.add((*base, "goto"), "no preset for {who}; give each camera one", camera)
    for camera in names:
        preset = alarm.preset_for(camera)
        path: Path = (*base, "goto", camera) if isinstance(alarm.goto, dict) else (*base, "goto")
        cam = site.cameras[camera]
        if preset == "home" and cam.home is None:
            grouped.add(path, "{who} {has} no home preset (home: in the site)", camera)
        if preset == "wash" and cam.wash_preset is None:
            grouped.add(path, "{who} {has} no wash preset (wash_preset: in the site)", camera)
    limit = site.defaults.alarm_hold_limit
    if alarm.hold is not None and alarm.hold > limit:
        problems.append(
            Problem(
                (*base, "hold"),
                f"hold {format_duration(alarm.hold)} is over the site's limit of "
                f"{format_duration(limit)} (site.defaults.alarm_hold_limit)",
            )
        )
    return problems + grouped.problems()


def _check_relay_job(
    site: Site,
    job: RelayJob,
    names: list[str],
    *,
    base: Path,
    grouped: _Grouped,
    problems: list[Problem],
) -> None:
    for name in names:
        camera = site.cameras[name]
        number = camera.aux_number(job.aux)
        if number is None:
            grouped.add((*base, "aux"), _no_output(job.aux, camera), name)
            continue
        if job.for_ is not None:
            _check_length(site, camera, job.for_, path=(*base, "for"), who=name, grouped=grouped)
        limit = site.relay_limit(camera.aux_name(number))
        if job.for_ is not None and job.for_ > limit:
            problems.append(
                Problem(
                    (*base, "for"),
                    f"{_aux_words(camera, number)} on for {format_duration(job.for_)} is over "
                    f"the site's limit of {format_duration(limit)} (site.defaults.relay_limits)",
                )
            )


def _aux_words(camera: Camera, number: int) -> str:
    name = camera.aux_name(number)
    return f"{name} (aux {number})" if name else f"aux {number}"


def _check_steps(
    site: Site,
    routine: StepRoutine,
    names: list[str],
    *,
    base: Path,
    grouped: _Grouped,
    problems: list[Problem],
) -> None:
    over: dict[Path, str] = {}
    for index, step in enumerate(routine.steps):
        here: Path = (*base, "steps", index)
        # What a step finds on a camera comes from the camera's bus, presets and
        # outputs alone: worked out once for cameras alike (the bench site's 96
        # cameras and 33 steps: 3,168 looks, 0.02 s of its 0.14 s under cProfile).
        found: dict[tuple[object, ...], list[tuple[Path, str]]] = {}
        for name in names:
            camera = site.cameras[name]
            alike = (camera.bus, camera.home, camera.wash_preset, *camera.aux.items())
            templates = found.get(alike)
            if templates is None:
                templates = found[alike] = _step_templates(site, camera, step, here, over)
            for path, template in templates:
                grouped.add(path, template, name)
    problems.extend(Problem(path, message) for path, message in over.items())
    rounds: dict[timedelta, int] = {}
    for name in names:
        camera = site.cameras[name]
        if routine.end == "home" and camera.home is None:
            grouped.add(
                (*base, "end"),
                "{who} {has} no home preset for end: home (the default for tours); "
                "give the camera home: or set end: stay",
                name,
            )
        transit = site.transit_of(name)
        if transit not in rounds:
            rounds[transit] = _round_ms(site, routine, name)
        if rounds[transit] == 0:
            grouped.add(
                (*base, "steps"), "a round of steps takes no time on {who}; give a dwell", name
            )


def _step_templates(
    site: Site, camera: Camera, step: Step, here: Path, over: dict[Path, str]
) -> list[tuple[Path, str]]:
    """What ``step`` lacks on ``camera``, as ``(path, template)`` for :class:`_Grouped`;
    a relay step over the site's limit goes to ``over`` (the first camera found says)."""
    out: list[tuple[Path, str]] = []
    timed = _timed(step)
    if timed is not None:
        key, length = timed
        problem = _length_problem(site, camera, length)
        if problem is not None:
            out.append(((*here, key), problem))
    if isinstance(step, GotoStep) and step.goto == "home" and camera.home is None:
        out.append(((*here, "goto"), "{who} {has} no home preset (home: in the site)"))
    if isinstance(step, GotoStep) and step.goto == "wash" and camera.wash_preset is None:
        out.append(((*here, "goto"), "{who} {has} no wash preset (wash_preset: in the site)"))
    if isinstance(step, WashStep | WiperStep | LightsStep | AuxStep):
        key = step.verb
        number = camera.aux_number(step.output)
        if number is None:
            need = (
                "a wash step needs a camera with a wash output; {who} {has} " + _outputs(camera)
                if isinstance(step, WashStep)
                else _no_output(step.output, camera)
            )
            out.append(((*here, key), need))
            return out
        limit = site.relay_limit(camera.aux_name(number))
        if step.duration > limit and (*here, key) not in over:
            over[(*here, key)] = (
                f"{_aux_words(camera, number)} on for {format_duration(step.duration)} "
                f"is over the site's limit of {format_duration(limit)} "
                "(site.defaults.relay_limits)"
            )
    return out


def _timed(step: object) -> tuple[str, timedelta] | None:
    """The field and length of a step that opens and closes (move, patrol, autopan, relay)."""
    if isinstance(step, MoveStep | PatrolStep):
        return "for", step.for_
    if isinstance(step, AutopanStep):
        return "autopan", step.autopan
    if isinstance(step, AuxStep):
        return "for", step.for_
    if isinstance(step, WashStep | WiperStep | LightsStep):
        return step.verb, step.duration
    return None


def _check_length(
    site: Site, camera: Camera, length: timedelta, *, path: Path, who: str, grouped: _Grouped
) -> None:
    problem = _length_problem(site, camera, length)
    if problem is not None:
        grouped.add(path, problem, who)


def _length_problem(site: Site, camera: Camera, length: timedelta) -> str | None:
    """The template for a step that opens and closes too fast for ``camera``'s bus."""
    # The arbiter keeps frames to one address apart, so a shorter step would silently
    # last that long instead: say so where it is written.
    bus = site.buses.get(camera.bus) if camera.bus is not None else None
    least = shortest_timed_step(bus)
    if length >= least:
        return None
    return (
        f"{format_duration(length)} is shorter than two frames to {{who}} can be apart "
        f"on its bus ({format_duration(least)}: address_gap and frame time); "
        f"give at least {format_duration(least)}"
    )


def _round_ms(site: Site, routine: StepRoutine, camera: str) -> int:
    total = 0
    for step in routine.steps:
        if isinstance(step, GotoStep):
            transit = step.transit if step.transit is not None else site.transit_of(camera)
            dwell = step.dwell if step.dwell is not None else routine.dwell
            total += ms(transit) + ms(dwell) + ms(routine.jitter)
        else:
            total += 1  # every other step has a positive duration by its schema
    return total


# --- calendar ------------------------------------------------------------------------


# Who holds a camera when: (start, end, index into the bundle's routines), in whole
# microseconds since the epoch. Plain int tuples: a 14-day horizon of an hourly job on
# 96 cameras is 32,000 of them, and datetimes cost ten times as much to make and sort.
_Interval = tuple[int, int, int]
_START, _END, _ROUTINE = itemgetter(0), itemgetter(1), itemgetter(2)
_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


def _micros(instant: datetime) -> int:
    delta = instant - _EPOCH
    return (delta.days * 86_400 + delta.seconds) * 1_000_000 + delta.microseconds


def _instant(micros: int) -> datetime:
    return _EPOCH + timedelta(microseconds=micros)


def check_calendar(
    bundle: Bundle,
    now: datetime,
    *,
    horizon: timedelta = DEFAULT_HORIZON,
    load_horizon: timedelta = DEFAULT_LOAD_HORIZON,
) -> list[Problem]:
    site = bundle.site
    until = now + horizon
    # Routines often share a schedule (a night window, an hourly cron): each is worked
    # out once (5,000 tours on 53 windows: 2.4 s of the calendar's 4 s before).
    by_schedule: dict[Schedule, list[Occurrence]] = {}
    found: dict[str, list[Occurrence]] = {}
    for r in bundle.routines():
        hit = by_schedule.get(r.schedule)
        if hit is None:
            hit = by_schedule[r.schedule] = occurrences(r.schedule, site.place, now, until)
        found[r.name] = hit
    busy = _busy_cameras(bundle, found)
    problems = _overlaps(bundle, busy)
    problems.extend(_relay_windows(bundle, found, busy))
    problems.extend(_bus_load(bundle, now, now + load_horizon))
    return problems


def _busy_cameras(bundle: Bundle, found: dict[str, list[Occurrence]]) -> dict[str, list[_Interval]]:
    """``camera -> intervals`` in which each routine holds it, in start order."""
    site = bundle.site
    busy: dict[str, list[_Interval]] = defaultdict(list)
    for index, routine in enumerate(bundle.routines()):
        repeatable = isinstance(routine, RelayJob) or not (routine.random or routine.jitter)
        # Runs of one length hold each camera for the same stretch after their start:
        # worked out once, then laid at every start by C-level maps (an hourly job on
        # 96 cameras over 14 days: 32,000 intervals, 0.016 s of a Python loop each).
        starts_of: dict[timedelta | None, list[int]] = {}
        for occurrence in found[routine.name]:
            length = occurrence.duration
            start = _micros(occurrence.start)
            if repeatable:
                starts_of.setdefault(length, []).append(start)
                continue
            for camera, lo, hi in _spans(site, routine, occurrence):
                busy[camera].append((start + lo, start + hi, index))
        for length, starts in starts_of.items():
            occurrence = next(o for o in found[routine.name] if o.duration == length)
            for camera, lo, hi in _spans(site, routine, occurrence):
                busy[camera].extend(
                    zip(
                        map(lo.__add__, starts),
                        map(hi.__add__, starts),
                        repeat(index),
                        strict=False,
                    )
                )
    for intervals in busy.values():
        # Ties on (start, end) keep the routines' order, as a stable sort on both would.
        intervals.sort()
    return busy


def _spans(site: Site, routine: Routine, occurrence: Occurrence) -> list[tuple[str, int, int]]:
    """``(camera, start, end)`` of the stretches an occurrence holds each camera, in
    microseconds from its start."""
    # Seconds (from milliseconds) to microseconds, as timedelta(seconds=) rounds.
    return [
        (camera, round(lo * 1_000_000), round(hi * 1_000_000))
        for camera, (lo, hi) in camera_extents(site, routine, occurrence).items()
    ]


def _class(routine: Routine) -> str:
    return "tour" if routine.kind == "tour" else "maintenance job"


def _when(instant: datetime, zone: ZoneInfo) -> str:
    local = instant.astimezone(zone)
    return local.strftime("%Y-%m-%d %H:%M:%S %Z (%a)")


def _overlaps(bundle: Bundle, busy: dict[str, list[_Interval]]) -> list[Problem]:
    zone = bundle.site.zone
    routines = bundle.routines()
    # Relay schedules switch an output; they do not drive the head.
    groups_of = [None if isinstance(r, RelayJob) else (_class(r), r.priority) for r in routines]
    first: dict[tuple[int, int], tuple[int, int, str]] = {}
    for camera, intervals in busy.items():
        labels = list(map(groups_of.__getitem__, map(_ROUTINE, intervals)))
        for label in dict.fromkeys(labels):  # in order of first appearance
            if label is None:
                continue
            group = list(compress(intervals, map(eq, labels, repeat(label))))
            if not _any_overlap(group):
                continue
            # In start order, so each interval meets only those that start before it
            # ends: a sweep, not every pair.
            count = len(group)
            for i, (a_start, a_end, a_index) in enumerate(group):
                for j in range(i + 1, count):
                    b_start, b_end, b_index = group[j]
                    if b_start >= a_end:
                        break
                    if a_index == b_index and a_start == b_start:
                        continue
                    key = (a_index, b_index) if a_index <= b_index else (b_index, a_index)
                    lo = b_start  # the later start: the group is in start order
                    if key not in first or lo < first[key][0]:
                        first[key] = (lo, min(a_end, b_end), camera)
    problems: list[Problem] = []
    for (one_index, two_index), (lo, hi, camera) in first.items():
        one, later = routines[one_index].name, routines[two_index]
        two = later.name
        what = f"{_class(later)}s"
        priority = later.priority
        when = f"{_when(_instant(lo), zone)} to {_when(_instant(hi), zone)}"
        if one == two:
            text = (
                f"{_class(later)} {one} overlaps itself on camera {camera}: a run lasts past "
                f"the next start, first {when}"
            )
        else:
            text = (
                f"{what} {one} and {two} both drive camera {camera} at priority {priority}: "
                f"first overlap {when}; give one a higher priority or move its schedule"
            )
        problems.append(Problem((section_of(later), two, "schedule"), text))
    return problems


def _any_overlap(group: list[_Interval]) -> bool:
    """Whether some interval of ``group`` (in start order) starts before an earlier one
    ends. If none starts before the one just before it ends, each end is the latest
    so far, so comparing neighbours is enough: C-level maps, the usual answer no."""
    ends = map(_END, group)
    return any(map(lt, map(_START, islice(group, 1, None)), ends))


def _relay_windows(
    bundle: Bundle, found: dict[str, list[Occurrence]], busy: dict[str, list[_Interval]]
) -> list[Problem]:
    site = bundle.site
    zone = site.zone
    problems: list[Problem] = []
    for routine in bundle.routines():
        if not isinstance(routine, RelayJob) or routine.for_ is not None:
            continue
        reported = False
        for occurrence in found[routine.name]:
            length = occurrence.duration
            if length is None or reported:
                continue
            for name in bundle.cameras_of(routine):
                camera = site.cameras[name]
                number = camera.aux_number(routine.aux)
                assert number is not None  # checked statically
                limit = site.relay_limit(camera.aux_name(number))
                lead = timedelta(milliseconds=ms(routine.stagger)) * bundle.cameras_of(
                    routine
                ).index(name)
                held = length - lead
                if held > limit:
                    problems.append(
                        Problem(
                            ("relays", routine.name, "schedule"),
                            f"{_aux_words(camera, number)} of camera {name} would stay on "
                            f"{format_duration(held)} from {_when(occurrence.start + lead, zone)}, "
                            f"over the site's limit of {format_duration(limit)} "
                            "(site.defaults.relay_limits)",
                        )
                    )
                    reported = True
                    break
    problems.extend(_relay_conflicts(bundle, busy))
    return problems


def _switched(site: Site, routine: Routine, camera: str) -> set[int]:
    """The outputs a routine switches on a camera."""
    cam = site.cameras[camera]
    if isinstance(routine, RelayJob):
        number = cam.aux_number(routine.aux)
        return {number} if number is not None else set()
    out: set[int] = set()
    for step in routine.steps:
        if isinstance(step, WashStep | WiperStep | LightsStep | AuxStep):
            number = cam.aux_number(step.output)
            if number is not None:
                out.add(number)
    return out


def _relay_conflicts(bundle: Bundle, busy: dict[str, list[_Interval]]) -> list[Problem]:
    site = bundle.site
    zone = site.zone
    routines = bundle.routines()
    relays = [isinstance(r, RelayJob) for r in routines]
    reported: set[tuple[str, str]] = set()
    problems: list[Problem] = []
    if not any(relays):
        return problems
    for camera, intervals in busy.items():
        if not any(map(relays.__getitem__, map(_ROUTINE, intervals))):
            continue
        switched: dict[int, set[int]] = {}

        def outputs(
            index: int, camera: str = camera, switched: dict[int, set[int]] = switched
        ) -> set[int]:
            if index not in switched:
                switched[index] = _switched(site, routines[index], camera)
            return switched[index]

        # Intervals are in start order: one that starts more than the longest interval
        # before a hold cannot reach it, and none that starts after it ends can.
        longest = max(end - start for start, end, _ in intervals)
        for position, (hold_start, hold_end, hold_index) in enumerate(intervals):
            if not relays[hold_index]:
                continue
            hold = routines[hold_index]
            held = outputs(hold_index)
            first = bisect_left(intervals, (hold_start - longest,))
            for other_position in range(first, len(intervals)):
                other_start, other_end, other_index = intervals[other_position]
                if other_start >= hold_end:
                    break
                if other_position == position or other_end <= hold_start:
                    continue
                other = routines[other_index]
                if other.name == hold.name:
                    continue
                shared = held & outputs(other_index)
                key = tuple(sorted((hold.name, other.name)))
                if not shared or (key[0], key[1]) in reported:
                    continue
                reported.add((key[0], key[1]))
                number = min(shared)
                at = _instant(max(hold_start, other_start))
                word = "relay" if isinstance(other, RelayJob) else _class(other)
                problems.append(
                    Problem(
                        (section_of(other), other.name, "schedule"),
                        f"{word} {other.name} switches "
                        f"{_aux_words(site.cameras[camera], number)} of camera {camera} while "
                        f"relay {hold.name} holds it on, first at {_when(at, zone)}",
                    )
                )
    return problems


def _bus_load(bundle: Bundle, start: datetime, end: datetime) -> list[Problem]:
    site = bundle.site
    problems: list[Problem] = []
    # Bounded from each routine's steps and the spans its runs hold, with frames counted
    # only where the bound is over (scheduler.tour.capacity).
    for bound, peak in bus_peaks(bundle, start, end):
        if peak.frames <= bound.capacity or peak.at is None:
            continue
        bus = site.buses[bound.bus]
        problems.append(
            Problem(
                ("site", "buses", bound.bus),
                f"bus {bound.bus} must carry {peak.frames} frames in the second from "
                f"{_when(peak.at, site.zone)} ({', '.join(peak.sources[:3])}), "
                f"more than the {bound.capacity} its line carries at {bus.baud} "
                f"{bus.format}; stagger the cameras or lengthen the dwells",
            )
        )
    return problems
