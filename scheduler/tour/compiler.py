"""PURE: one occurrence of a tour or job -> a FrameSchedule of timed, typed commands.

The compiler owns the safety shape of every plan: each movement (manual move, native
patrol, autopan) is followed by a Stop when its step ends, each relay ON by its OFF,
and when a window closes the step in progress is cut short (its Stop / OFF moved to
the close) and the camera goes to its end position. Offsets are whole milliseconds
from the occurrence start, so the same inputs give the same plan to the millisecond.

Randomness (random order, dwell jitter) comes from a seed: the routine's ``seed`` if
it has one, else one derived from its name and the occurrence start, so a restart
recompiles exactly the plan that was running. Each camera draws from its own stream.

Times inside one camera's plan::

    lead (i x stagger) | step | step | ... | step (cut at the window end) | end position
    0 ................................................................ duration

A plan is one an idle bus plays exactly on time. The bus arbiter keeps frames to one
address apart (the bus's ``address_gap``, and at least a slot of the line) and sends
a stop more than once, each copy a repeat gap after the last; so two commands of one
camera are at least :func:`address_spacing` apart, counted from the earlier one
(with its copies). Where the steps put them closer (a Stop and the next step's
command at one instant, a zoom speed and its move), the later command is moved later
by just what is missing. A step so moved starts (its span) when its first command
goes and still ends when planned: its dwell is counted from its planned start, so
nothing after it drifts. Three rules bound the moves:

* a step whose first command would so be pushed past the step's planned end is left
  out (it would get none of its time: only a step shorter than the spacing can);
* nothing is moved past the window's close: commands the spacing would push past it
  are pulled back instead, each to the spacing before the one after it, which sends
  the cut step's Stop / OFF a little early and keeps the end position at the close;
* a step whose first command that would pull before the step's planned start is
  left out too.

An occurrence without a window (a job) has no close to keep: its end position may
come up to :data:`TAIL_SPACINGS` spacings after its last step's planned end, which
:func:`longest_run` allows for.
"""

from __future__ import annotations

import hashlib
import math
import random
from bisect import bisect_left
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime, timedelta
from functools import cached_property, lru_cache
from itertools import accumulate, chain, compress, repeat, starmap
from math import floor
from operator import itemgetter, le, mul, sub
from typing import Literal, NamedTuple

from scheduler.bus.lanes import Lane
from scheduler.bus.pacing import LineTiming
from scheduler.errors import TourError
from scheduler.protocol import (
    Autopan,
    AuxOff,
    AuxOn,
    Command,
    GotoPreset,
    Move,
    RunPatrol,
    Stop,
    ZoomLensSpeed,
)
from scheduler.protocol.commands import DEFAULT_SPEED
from scheduler.tour.calendar import Occurrence
from scheduler.tour.fields import DIRECTIONS, ms
from scheduler.tour.model import (
    AutopanStep,
    AuxStep,
    Bus,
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
    WaitStep,
    WashStep,
    WiperStep,
)

__all__ = [
    "END_STEP",
    "TAIL_SPACINGS",
    "Event",
    "FrameSchedule",
    "FrameTimes",
    "SpanRow",
    "StepSpan",
    "Tag",
    "TimedCommand",
    "address_spacing",
    "camera_extents",
    "compile_occurrence",
    "derive_seed",
    "frame_times",
    "longest_run",
    "resolve_cameras",
]

#: ``Tag.step`` of the commands that close a plan (the end position).
END_STEP = -1
ZERO = timedelta(0)


class Tag(NamedTuple):
    """Where a command came from: the routine, the step (index into its steps, or
    END_STEP), the step's words, and the round of the repeat (0 first)."""

    source: str
    step: int
    label: str
    round: int = 0


class TimedCommand(NamedTuple):
    """One command, ``offset_s`` seconds after the occurrence start, for ``address``
    (1-96) on the bus of ``camera``."""

    offset_s: float
    address: int
    command: Command
    lane: Lane
    tag: Tag
    camera: str


class StepSpan(NamedTuple):
    """When one step runs on one camera, in seconds from the occurrence start."""

    camera: str
    address: int
    step: int
    round: int
    verb: str
    label: str
    start_s: float
    end_s: float

    def contains(self, offset_s: float) -> bool:
        return self.start_s <= offset_s < self.end_s


#: One command in compact form: (offset ms, camera index, index into the plan's
#: ``command_table``, step, round).
Event = tuple[int, int, int, int, int]
#: One step in compact form: (start ms, end ms, camera index, step, round).
SpanRow = tuple[int, int, int, int, int]

_SAFETY_TYPES = (Stop, AuxOff)


@dataclass(frozen=True, slots=True)
class CameraRows:
    """One camera's part of a plan, as columns of ints, in time order.

    Its commands: ``times`` (offset, ms), ``which`` (index into the plan's
    ``command_table``), ``steps`` (index into the routine's steps, or END_STEP) and
    ``rounds``; its steps: ``span_starts``, ``span_ends`` (ms), ``span_steps`` and
    ``span_rounds``. Columns a camera's plan has alike are one tuple (a walk of
    presets: a command a step, at its start). ``times`` and ``span_starts`` are
    sorted, so a stretch of them is a bisection.
    """

    times: tuple[int, ...] = ()
    which: tuple[int, ...] = ()
    steps: tuple[int, ...] = ()
    rounds: tuple[int, ...] = ()
    span_starts: tuple[int, ...] = ()
    span_ends: tuple[int, ...] = ()
    span_steps: tuple[int, ...] = ()
    span_rounds: tuple[int, ...] = ()

    @classmethod
    def of(cls, events: Sequence[Event], spans: Sequence[SpanRow]) -> CameraRows:
        """The columns of one camera's ``events`` and ``spans`` (each in time order)."""
        times, _, which, steps, rounds = _columns(events)
        starts, ends, _, span_steps, span_rounds = _columns(spans)
        return cls(times, which, steps, rounds, starts, ends, span_steps, span_rounds)

    def shifted(self, delta: int) -> CameraRows:
        """The same rows ``delta`` ms later."""
        if not delta:
            return self
        later = delta.__add__
        times = tuple(map(later, self.times))
        starts = times if self.span_starts is self.times else tuple(map(later, self.span_starts))
        ends = tuple(map(later, self.span_ends))
        return replace(self, times=times, span_starts=starts, span_ends=ends)

    def events(self, camera: int) -> Iterator[Event]:
        """The commands as :data:`Event` rows of camera index ``camera``."""
        # Not strict: ``repeat`` is endless; the columns are of one length.
        return zip(self.times, repeat(camera), self.which, self.steps, self.rounds, strict=False)

    def span_rows(self, camera: int) -> Iterator[SpanRow]:
        """The steps as :data:`SpanRow` rows of camera index ``camera``."""
        return zip(
            self.span_starts,
            self.span_ends,
            repeat(camera),
            self.span_steps,
            self.span_rounds,
            strict=False,
        )


_NO_ROWS = CameraRows()


def _columns(rows: Sequence[tuple[int, ...]]) -> list[tuple[int, ...]]:
    """Five-int rows as five columns."""
    if not rows:
        return [()] * 5
    return list(zip(*rows, strict=True))


class StreamTooDense(TourError):
    """A plan whose last commands, pulled back from the window's close, would move
    commands already handed out: compile it whole."""


@dataclass(frozen=True)
class FrameSchedule:
    """The compiled plan of one occurrence: sorted commands, step spans, duration.

    ``start`` is the occurrence start (aware, UTC); a command is due at
    ``start + offset_s``. ``commands`` are sorted by offset, ties kept in camera order
    and then in the order they must reach the wire (a Stop before the next step);
    ``spans`` are the steps, by start. ``duration_s`` is the window length for a
    window occurrence, else when the last camera is done.

    The plan is held per camera (``rows``, one :class:`CameraRows` for each of
    ``camera_names``): columns of ints, the offsets in milliseconds, the rest indexes
    into ``command_table`` and the routine's steps. ``events`` and ``span_rows`` (the
    cameras' rows merged, as tuples of ints) and ``commands`` and ``spans`` (as
    values) are built from them on first use. A day of 96 cameras is ~460,000
    commands: eight tuples a camera as columns, where its merged rows are 920,000
    tuples, which cost a compile 0.13 s to build and 0.10 s to sort (cProfile, the
    bench site) and the cyclic collector a pass over each. What reads a plan a camera
    at a time (the engine's tracks, the preview's counts and loads) never builds them.
    """

    source: str
    kind: Literal["tour", "job"]
    priority: int
    start: datetime
    duration_s: float
    seed: int
    camera_names: tuple[str, ...]
    addresses: tuple[int, ...]
    labels: tuple[str, ...]
    verbs: tuple[str, ...]
    end_labels: tuple[str, ...]
    command_table: tuple[Command, ...]
    rows: tuple[CameraRows, ...]

    @property
    def end(self) -> datetime:
        return self.start + timedelta(seconds=self.duration_s)

    def due(self, command: TimedCommand) -> datetime:
        """The wall-clock instant (UTC) a command is due."""
        return self.start + timedelta(milliseconds=round(command.offset_s * 1000))

    @cached_property
    def events(self) -> tuple[Event, ...]:
        """Every command as ``(offset ms, camera index, command-table index, step,
        round)``, by offset; ties in camera order, then in each camera's order."""
        out: list[Event] = []
        for camera, rows in enumerate(self.rows):
            out.extend(rows.events(camera))
        out.sort(key=_first)  # stable: the cameras' order stays at a tie
        return tuple(out)

    @cached_property
    def span_rows(self) -> tuple[SpanRow, ...]:
        """Every step as ``(start ms, end ms, camera index, step, round)``, by start."""
        out: list[SpanRow] = []
        for camera, rows in enumerate(self.rows):
            out.extend(rows.span_rows(camera))
        out.sort(key=_first)
        return tuple(out)

    @cached_property
    def commands(self) -> tuple[TimedCommand, ...]:
        tags: dict[int, Tag] = {}
        names, addresses, table = self.camera_names, self.addresses, self.command_table
        lanes = [Lane.SAFETY if isinstance(c, _SAFETY_TYPES) else Lane.SCHEDULED for c in table]
        # tuple.__new__ skips the NamedTuple's Python-level __new__ (a third of the cost).
        new = tuple.__new__
        out: list[TimedCommand] = []
        for offset, camera, which, step, rnd in self.events:
            key = rnd << 16 | step if step != END_STEP else -1 - camera
            tag = tags.get(key)
            if tag is None:
                tag = tags[key] = Tag(self.source, step, self._label(step, camera), rnd)
            row = (offset / 1000, addresses[camera], table[which], lanes[which], tag, names[camera])
            out.append(new(TimedCommand, row))
        return tuple(out)

    @cached_property
    def spans(self) -> tuple[StepSpan, ...]:
        names, addresses = self.camera_names, self.addresses
        return tuple(
            StepSpan(
                names[camera],
                addresses[camera],
                step,
                rnd,
                "end" if step == END_STEP else self.verbs[step],
                self._label(step, camera),
                start / 1000,
                end / 1000,
            )
            for start, end, camera, step, rnd in self.span_rows
        )

    def _label(self, step: int, camera: int) -> str:
        return self.end_labels[camera] if step == END_STEP else self.labels[step]

    def cameras(self) -> list[str]:
        """The cameras this plan gives steps to, in the routine's order."""
        names = zip(self.camera_names, self.rows, strict=True)
        return [name for name, rows in names if rows.span_starts]

    def for_camera(self, camera: str) -> FrameSchedule:
        """The part of the plan for one camera."""
        index = self.camera_names.index(camera) if camera in self.camera_names else -1
        rows = tuple(r if i == index else _NO_ROWS for i, r in enumerate(self.rows))
        return replace(self, rows=rows)

    def with_rows(self, events: Iterable[Event], spans: Iterable[SpanRow]) -> FrameSchedule:
        """The plan with ``events`` and ``spans`` (each camera's in time order) instead
        of its own rows: what is left of it after a resume, or nothing (none given)."""
        per_event: list[list[Event]] = [[] for _ in self.camera_names]
        per_span: list[list[SpanRow]] = [[] for _ in self.camera_names]
        for event in events:
            per_event[event[1]].append(event)
        for span in spans:
            per_span[span[2]].append(span)
        rows = tuple(map(CameraRows.of, per_event, per_span))
        return replace(self, rows=rows)

    def extents(self) -> dict[str, tuple[float, float]]:
        """``camera -> (start_s, end_s)``: from its first step to its end position."""
        found = [
            (min(rows.span_starts), index, max(rows.span_ends))
            for index, rows in enumerate(self.rows)
            if rows.span_starts
        ]
        # In the order the cameras' first steps start (a tie: the routine's order).
        found.sort()
        return {self.camera_names[i]: (lo / 1000, hi / 1000) for lo, i, hi in found}

    def step_spans(self, camera: str) -> dict[tuple[int, int], tuple[float, float]]:
        """``(round, step index) -> (start_s, end_s)`` for one camera."""
        return {(s.round, s.step): (s.start_s, s.end_s) for s in self.spans if s.camera == camera}


def derive_seed(name: str, start: datetime) -> int:
    """A seed from a routine's name and an occurrence start (stable across processes)."""
    text = f"{name}\n{start.astimezone(UTC).isoformat()}"
    return int.from_bytes(hashlib.blake2b(text.encode(), digest_size=8).digest(), "big")


def _camera_rng(seed: int, camera: str, routine: Routine) -> random.Random | None:
    """The camera's own stream; None for a routine that draws nothing (seeding one costs
    as much as planning a one-step job)."""
    if isinstance(routine, RelayJob) or not (routine.random or routine.jitter):
        return None
    text = f"{seed}:{camera}"
    return random.Random(int.from_bytes(hashlib.blake2b(text.encode(), digest_size=8).digest()))


def resolve_cameras(site: Site, routine: Routine) -> list[str]:
    """The cameras a routine drives, in order; TourError for a name the site lacks."""
    if routine.cameras == "all":
        return list(site.cameras)
    missing = [name for name in routine.cameras if name not in site.cameras]
    if missing:
        raise TourError(f"{routine.name}: no camera {missing[0]!r} on site {site.name}")
    return list(routine.cameras)


#: The most spacings a job's end position can come after its last step's planned end
#: (the step's first command no later than that end, its zoom speed, move and Stop
#: each a spacing after the one before, then the end position).
TAIL_SPACINGS = 3


def address_spacing(bus: Bus | None, command: Command) -> float:
    """Seconds from ``command``'s first frame to the soonest the bus arbiter lets the next
    frame to the same address start, on an otherwise idle line (``bus`` None: a 9600
    8N1 line with no gaps).

    Frames to one address are the bus's ``address_gap`` apart and at least a slot (the
    line's frame time and extra gap); a command the arbiter repeats (a stop) sends its
    copies first, each the repeat gap after the last, and no sooner than that spacing.
    The copies and the repeat gap are the arbiter's own defaults, which the engine runs.
    """
    return _spacing_s(bus, line_timing(bus).copies(command.kind))


# Cached by the bus's value (a bus is a frozen model, a LineTiming immutable): the
# calendar checks of 5,000 tours asked ~75,000 times for one bus's timing, 0.34 s of
# their 3.7 s under cProfile.
@lru_cache(maxsize=64)
def line_timing(bus: Bus | None) -> LineTiming:
    """The timing of ``bus``'s line (None: a 9600 8N1 line with no gaps), with the
    arbiter's own stop copies and repeat gap: what the engine's arbiter is built with."""
    if bus is None:
        return LineTiming()
    return LineTiming(
        bus.line_format,
        extra_gap=bus.gap.total_seconds(),
        address_gap=bus.address_gap.total_seconds(),
    )


@lru_cache(maxsize=256)
def _spacing_s(bus: Bus | None, copies: int) -> float:
    return line_timing(bus).spacing(copies)


def shortest_timed_step(bus: Bus | None) -> timedelta:
    """The least a step that opens and closes (move then stop, ON then OFF) can last on
    ``bus``: its two frames to one address are an :func:`address_spacing` apart."""
    return timedelta(milliseconds=_ms_up(_spacing_s(bus, 1)))


def _widest_spacing(site: Site, camera: str) -> timedelta:
    """The largest :func:`address_spacing` of any command on ``camera``'s bus."""
    name = site.cameras[camera].bus
    bus = site.buses.get(name) if name is not None else None
    copies = max(1, *line_timing(bus).redundancy.values())
    return timedelta(milliseconds=_ms_up(_spacing_s(bus, copies)))


def _ms_up(seconds: float) -> int:
    # Whole ms on the plan's grid, rounded up (to the microsecond first: 0.08 s is
    # 80.00000000000001 ms as a float, and must not become 81).
    return math.ceil(round(seconds * 1_000_000) / 1000)


def compile_occurrence(
    site: Site, routine: Routine, occurrence: Occurrence, *, seed: int | None = None
) -> FrameSchedule:
    """The plan of ``routine`` for one occurrence (see the module docstring)."""
    seed, window, names, stagger = _setup(site, routine, occurrence, seed)
    end_labels: list[str] = []
    per_camera: list[CameraRows] = []
    finish = 0
    rows = _Rows({})
    # Without a window to cut them, the rows of a routine that draws nothing are the
    # same on cameras alike, but for their stagger: worked out once, then moved (a day
    # of an hourly job on 96 cameras: 2,304 camera plans, 0.07 s of a preview's 0.45 s).
    alike_done: dict[tuple[object, ...], tuple[CameraRows, int, str]] = {}
    for index, name in enumerate(names):
        lead = index * stagger
        plan = _CameraPlan(site, routine, name, index, rows)
        if window is None or lead < window:
            # Staggered past the close, a camera has no turn this time.
            rng = None if isinstance(routine, RelayJob) else _camera_rng(seed, name, routine)
            alike = _alike(site, name) if window is None and rng is None else None
            done = alike_done.get(alike) if alike is not None else None
            if done is not None:
                out, length, plan.end_label = done
                plan.out, plan.t = out.shifted(lead), lead + length
            elif isinstance(routine, RelayJob):
                plan.relay_hold(routine, lead, window)
            else:
                plan.steps(routine, lead, window, rng)
            if alike is not None and done is None:
                alike_done[alike] = (plan.out.shifted(-lead), plan.t - lead, plan.end_label)
            finish = max(finish, plan.t)
        end_labels.append(plan.end_label)
        per_camera.append(plan.out)
    duration = window if window is not None else finish
    return _schedule(
        site,
        routine,
        occurrence,
        seed=seed,
        names=names,
        duration_ms=duration,
        end_labels=end_labels,
        rows=rows,
        per_camera=per_camera,
    )


def _alike(site: Site, name: str) -> tuple[object, ...]:
    """What a camera's plan reads of it: its bus, transit, presets and outputs."""
    camera = site.cameras[name]
    return (camera.bus, site.transit_of(name), camera.home, camera.wash_preset, *camera.aux.items())


def _schedule(
    site: Site,
    routine: Routine,
    occurrence: Occurrence,
    *,
    seed: int,
    names: list[str],
    duration_ms: int,
    end_labels: list[str],
    rows: _Rows,
    per_camera: list[CameraRows] | None,
) -> FrameSchedule:
    """The :class:`FrameSchedule` of a compile (or, with no rows, a stream's header)."""
    labels: tuple[str, ...]
    verbs: tuple[str, ...]
    if isinstance(routine, RelayJob):
        labels, verbs = (routine.label(),), ("relay",)
    else:
        labels = tuple(step.label() for step in routine.steps)
        verbs = tuple(step.verb for step in routine.steps)
    return FrameSchedule(
        source=routine.name,
        kind=routine.kind,
        priority=routine.priority,
        start=occurrence.start.astimezone(UTC),
        duration_s=duration_ms / 1000,
        seed=seed,
        camera_names=tuple(names),
        addresses=tuple(site.cameras[n].address for n in names),
        labels=labels,
        verbs=verbs,
        end_labels=tuple(end_labels),
        command_table=tuple(rows.table),
        rows=tuple(per_camera) if per_camera is not None else (_NO_ROWS,) * len(names),
    )


_first = itemgetter(0)
_third = itemgetter(2)


def _setup(
    site: Site, routine: Routine, occurrence: Occurrence, seed: int | None
) -> tuple[int, int | None, list[str], int]:
    """The seed, the window (ms, None for a trigger), the cameras and the stagger."""
    if seed is None:
        own = None if isinstance(routine, RelayJob) else routine.seed
        seed = own if own is not None else derive_seed(routine.name, occurrence.start)
    window = ms(occurrence.end - occurrence.start) if occurrence.end is not None else None
    if window is not None and window <= 0:
        raise TourError(f"{routine.name}: occurrence at {occurrence.start} has no length")
    return seed, window, resolve_cameras(site, routine), ms(routine.stagger)


def longest_run(site: Site, routine: Routine) -> timedelta | None:
    """An upper bound on how long one run lasts, or None if only its window ends it."""
    names = resolve_cameras(site, routine)
    lead = routine.stagger * max(0, len(names) - 1)
    # The spacing of one address may send the end position a little after the last step.
    tail = TAIL_SPACINGS * max((_widest_spacing(site, name) for name in names), default=ZERO)
    if isinstance(routine, RelayJob):
        return None if routine.for_ is None else lead + routine.for_ + tail
    if isinstance(routine.repeat, timedelta):
        return lead + routine.repeat + tail
    if routine.repeat == "forever":
        return None
    widest = ZERO
    for name in names:
        total = ZERO
        for step in routine.steps:
            total += _step_bound(site, routine, step, name)
        widest = max(widest, total)
    return lead + widest * routine.repeat + tail


def _step_bound(site: Site, routine: StepRoutine, step: Step, camera: str) -> timedelta:
    match step:
        case GotoStep():
            transit = step.transit if step.transit is not None else site.transit_of(camera)
            dwell = step.dwell if step.dwell is not None else routine.dwell
            return transit + dwell + routine.jitter
        case PatrolStep() | MoveStep() | AuxStep():
            return step.for_
        case AutopanStep():
            return step.autopan
        case WashStep() | WiperStep() | LightsStep():
            return step.duration
        case WaitStep():
            return step.wait
    raise AssertionError(step)  # pragma: no cover


def camera_extents(
    site: Site, routine: Routine, occurrence: Occurrence
) -> dict[str, tuple[float, float]]:
    """When each camera is busy with this occurrence, ``camera -> (start_s, end_s)``.

    A routine that repeats until its window closes holds each camera from its
    stagger lead to the close, so no compile is needed; the rest are compiled.
    """
    names = resolve_cameras(site, routine)
    stagger = ms(routine.stagger) / 1000
    if occurrence.end is not None:
        window = (occurrence.end - occurrence.start).total_seconds()
        holds = isinstance(routine, RelayJob) or routine.repeat == "forever"
        if holds:
            return {
                name: (i * stagger, window) for i, name in enumerate(names) if i * stagger < window
            }
    return compile_occurrence(site, routine, occurrence).extents()


@dataclass(frozen=True)
class FrameTimes:
    """When each command of one occurrence is due, per camera, without the commands.

    ``times[i]`` are the offsets (ms from ``start``) of every command camera ``i``
    of ``camera_names`` gets, in ascending order; ``stops[i]`` those of them that
    are Stops, likewise. The same plan as :func:`compile_occurrence` (same timeline
    code, same seed), at a fraction of the cost: a load count needs no more. (Sorted,
    a range of them is a bisection: a few long runs, so sorting costs little.)
    """

    start: datetime
    camera_names: tuple[str, ...]
    times: tuple[list[int], ...]
    stops: tuple[list[int], ...]


def frame_times(
    site: Site,
    routine: Routine,
    occurrence: Occurrence,
    *,
    seed: int | None = None,
    since_ms: int | None = None,
) -> FrameTimes:
    """:class:`FrameTimes` of ``routine`` for one occurrence.

    ``since_ms`` (from the start): times before it may be left out, every one from it
    on is there. A camera whose steps are one command each, none shorter than the
    spacing (so nothing moves), then skips the rounds before it at the cost of their
    draws alone: a look at a day's close needs no list of the day's frames.
    """
    seed, window, names, stagger = _setup(site, routine, occurrence, seed)
    rows = _Rows({})
    times: list[list[int]] = []
    stops: list[list[int]] = []
    for index, name in enumerate(names):
        lead = index * stagger
        plan = _CameraPlan(site, routine, name, index, rows, times_only=True)
        if window is None or lead < window:
            if isinstance(routine, RelayJob):
                plan.relay_hold(routine, lead, window)
            else:
                rng = _camera_rng(seed, name, routine)
                plan.steps(routine, lead, window, rng, skip_to=since_ms)
        assert plan.times is not None and plan.stops is not None
        plan.times.sort()
        plan.stops.sort()
        times.append(plan.times)
        stops.append(plan.stops)
    return FrameTimes(occurrence.start.astimezone(UTC), tuple(names), tuple(times), tuple(stops))


# A prepared step, as command-table indexes (-1: none): the first command that starts
# it and any more, the one that closes it (Stop / aux OFF), its transit and dwell (ms;
# 0 and its length for steps that are not goto), whether its dwell has jitter, and
# whether its close is a Stop.
_Prepared = tuple[int, tuple[int, ...], int, int, int, bool, bool]
_NEVER = 1 << 62
# Steps summed at a time; bounds the memory of one pass for very short steps.
_CHUNK_STEPS = 50_000


@dataclass
class _Rows:
    """What the cameras of a plan being built share: its command table."""

    table: dict[Command, int]
    # Prepared steps by what they read of a camera: cameras alike share one.
    prepared: dict[tuple[object, ...], list[_Prepared]] = field(default_factory=dict)

    # Per bus (by name), the spacing in ms after each command of ``table``, by index.
    gaps: dict[str | None, list[int]] = field(default_factory=dict)

    def command(self, command: Command) -> int:
        return self.table.setdefault(command, len(self.table))

    def gaps_on(self, site: Site, bus: str | None) -> list[int]:
        """The spacing after each command of the table, on ``bus`` (kept up to date)."""
        gaps = self.gaps.setdefault(bus, [])
        if len(gaps) < len(self.table):
            line = site.buses.get(bus) if bus is not None else None
            gaps.extend(_ms_up(address_spacing(line, c)) for c in list(self.table)[len(gaps) :])
        return gaps

    def stop_indexes(self) -> set[int]:
        """The table indexes of Stops (what a load count counts more than once)."""
        return {i for i, c in enumerate(self.table) if isinstance(c, Stop)}


class _CameraPlan:
    """The rows of one camera (ms integers); with ``times_only``, just when each
    command is due (``times``) and which of them are Stops (``stops``)."""

    def __init__(
        self,
        site: Site,
        routine: Routine,
        name: str,
        index: int,
        rows: _Rows,
        *,
        times_only: bool = False,
    ) -> None:
        self.site = site
        self.routine = routine
        self.name = name
        self.index = index
        self.camera: Camera = site.cameras[name]
        self.rows = rows
        #: the camera's rows, once worked out (not with ``times_only``)
        self.out = _NO_ROWS
        self.times: list[int] | None = [] if times_only else None
        self.stops: list[int] | None = [] if times_only else None
        self.t = 0
        self.end_label = ""

    # -- relay schedules -------------------------------------------------------------

    def relay_hold(self, job: RelayJob, lead: int, window: int | None) -> None:
        self._emit(*self._relay_rows(job, lead, window))

    def _relay_rows(
        self, job: RelayJob, lead: int, window: int | None
    ) -> tuple[list[Event], list[SpanRow]]:
        number = self._aux(job.aux)
        if window is not None:
            end = window
        else:
            assert job.for_ is not None  # the model requires for: on a trigger schedule
            end = lead + ms(job.for_)
        self.t = end
        on, off = self.rows.command(AuxOn(number)), self.rows.command(AuxOff(number))
        rows: list[Event] = [(lead, self.index, on, 0, 0), (end, self.index, off, 0, 0)]
        spans: list[SpanRow] = [(lead, end, self.index, 0, 0)]
        return self._spaced(rows, spans, _NEVER if window is None else window)

    # -- step routines ---------------------------------------------------------------

    def steps(
        self,
        routine: StepRoutine,
        lead: int,
        window: int | None,
        rng: random.Random | None,
        *,
        skip_to: int | None = None,
    ) -> None:
        """The camera's rows (with ``times_only`` and ``skip_to``, see :func:`frame_times`)."""
        limit = window
        if isinstance(routine.repeat, timedelta):
            until = lead + ms(routine.repeat)
            limit = until if limit is None else min(limit, until)
        rounds = routine.repeat if isinstance(routine.repeat, int) else None
        if rounds is None and limit is None:
            raise TourError(f"{routine.name}: repeat forever needs a window to end it")
        prepared = self.prepared_steps(routine)
        if skip_to is not None and not (
            self.times is not None and self._spaced_by_steps(routine, prepared)
        ):
            skip_to = None  # only times whose rows cannot move may be left out
        order, rounds_of, starts, ends = _timeline(
            routine,
            prepared,
            lead=lead,
            stop_at=_NEVER if limit is None else limit,
            last_round=_NEVER if rounds is None else rounds,
            rng=rng,
            skip_to=skip_to,
        )
        self.t = ends[-1] if ends else lead
        end = self._end(routine)
        camera_index = repeat(self.index)
        if self._plain_and_spaced(routine, prepared, starts, end):
            # The usual tour: one go-to a step, nothing closer than the spacing. The rows
            # are already in order, and nothing moves.
            if self.times is not None:
                self.times.extend(starts)
                if end is not None:
                    self.times.append(self.t)
                return
            firsts = [p[0] for p in prepared]
            # Steps whose commands are the table's first (each its own go-to, in step
            # order) have their indexes for commands: a copy, not a look-up per step.
            which = (
                order.copy()
                if firsts == list(range(len(firsts)))
                else list(map(firsts.__getitem__, order))
            )
            if end is not None:
                # The end position: its command, and its span of no length, at the close.
                for column, value in (
                    (starts, self.t),
                    (ends, self.t),
                    (which, end),
                    (order, END_STEP),
                    (rounds_of, 0),
                ):
                    column.append(value)
            # A command a step, at its start: the steps' columns are the commands'.
            times, steps, rnds = tuple(starts), tuple(order), tuple(rounds_of)
            self.out = CameraRows(times, tuple(which), steps, rnds, times, tuple(ends), steps, rnds)
            return
        rows = self._rows(prepared, order, rounds_of, starts, ends)
        if end is not None:
            rows.append((self.t, self.index, end, END_STEP, 0))
        spans = list(zip(starts, ends, camera_index, order, rounds_of, strict=False))
        if end is not None:
            spans.append((self.t, self.t, self.index, END_STEP, 0))
        self._emit(*self._spaced(rows, spans, _NEVER if window is None else window))

    def prepared_steps(self, routine: StepRoutine) -> list[_Prepared]:
        """The routine's steps worked out for this camera (shared by cameras alike)."""
        camera = self.camera
        alike = (
            self.site.transit_of(self.name),
            camera.home,
            camera.wash_preset,
            *camera.aux.items(),
        )
        prepared = self.rows.prepared.get(alike)
        if prepared is None:
            prepared = [self._prepare(routine, step) for step in routine.steps]
            self.rows.prepared[alike] = prepared
        return prepared

    # -- a chunk at a time (scheduler.tour.stream) -------------------------------------

    def relay_chunks(
        self, job: RelayJob, lead: int, window: int
    ) -> Iterator[tuple[list[Event], list[SpanRow]]]:
        """:meth:`relay_hold` as one chunk (its two rows are worked out at once)."""
        return iter([self._relay_rows(job, lead, window)])

    def step_chunks(
        self,
        routine: StepRoutine,
        lead: int,
        window: int,
        rng: random.Random | None,
        *,
        end: int | None,
        horizon: int,
        skip_to: int | None = None,
    ) -> Iterator[tuple[list[Event], list[SpanRow]]]:
        """:meth:`steps` a chunk of about ``horizon`` ms at a time: the same rows.

        ``skip_to``: chunks that end before it and whose one-command steps need no
        spacing are not built at all (the address's state after them is worked out from
        their times): a join in the middle of a night moves on at the timeline's cost.

        ``end`` is the end position (from :meth:`_end`, called beforehand so that the
        command table is complete before the first chunk). Each chunk is spaced from
        where the one before left the address free; the last two are held back and
        spaced together with the end position, so that pulling a cut step back from
        the close has the rows it could move. (A plan so dense that the pull-back would
        reach further back raises :class:`StreamTooDense`; compile it whole instead.)
        """
        limit = window
        if isinstance(routine.repeat, timedelta):
            limit = min(limit, lead + ms(routine.repeat))
        rounds = routine.repeat if isinstance(routine.repeat, int) else None
        prepared = self.prepared_steps(routine)
        gaps = self.rows.gaps_on(self.site, self.camera.bus)
        firsts = [p[0] for p in prepared]
        single = all(p[0] >= 0 and not p[1] and p[2] < 0 for p in prepared)
        free = -_NEVER
        held_raw: list[tuple[list[int], list[int], list[int], list[int]]] = []
        self.t = lead
        chunks = _timeline_chunks(
            routine,
            prepared,
            lead=lead,
            stop_at=limit,
            last_round=_NEVER if rounds is None else rounds,
            rng=rng,
            horizon=horizon,
        )
        Raw = tuple[list[int], list[int], list[int], list[int]]

        def built(raw: Raw) -> tuple[list[Event], list[SpanRow]]:
            order, rounds_of, starts, ends = raw
            if single:
                which = map(firsts.__getitem__, order)
                rows = list(zip(starts, repeat(self.index), which, order, rounds_of, strict=False))
            else:
                rows = self._rows(prepared, order, rounds_of, starts, ends)
            return rows, list(zip(starts, ends, repeat(self.index), order, rounds_of, strict=False))

        def passed(raw: Raw, free: int) -> int | None:
            """Where a skipped chunk leaves the address free (None: build it)."""
            order, _, starts, ends = raw
            if skip_to is None or not single or ends[-1] >= skip_to or starts[0] < free:
                return None
            which = list(map(firsts.__getitem__, order))
            if not all(map(le, map(gaps.__getitem__, which), map(sub, starts[1:], starts))):
                return None
            return starts[-1] + gaps[which[-1]]

        for raw in chunks:
            if not raw[2]:
                continue
            self.t = raw[3][-1]
            held_raw.append(raw)
            if len(held_raw) > 2:
                oldest = held_raw.pop(0)
                after = passed(oldest, free)
                if after is not None:
                    free = after
                    continue
                out, moved = self._spaced(*built(oldest), _NEVER, free)
                if out:
                    free = out[-1][0] + gaps[out[-1][2]]
                yield out, moved
        rows, spans = [], []
        for raw in held_raw:
            chunk_rows, chunk_spans = built(raw)
            rows.extend(chunk_rows)
            spans.extend(chunk_spans)  # the last, with the close
        if end is not None:
            rows.append((self.t, self.index, end, END_STEP, 0))
            spans.append((self.t, self.t, self.index, END_STEP, 0))
        out, moved = self._spaced(rows, spans, window, free)
        if out and out[0][0] < free:
            raise StreamTooDense(f"{routine.name}: {self.name}'s plan is too dense to stream")
        yield out, moved

    def _plain_and_spaced(
        self, routine: StepRoutine, prepared: list[_Prepared], starts: list[int], end: int | None
    ) -> bool:
        """Whether every step is one command and no two are closer than the spacing."""
        if not all(p[0] >= 0 and not p[1] and p[2] < 0 for p in prepared):
            return False
        gaps = self.rows.gaps_on(self.site, self.camera.bus)
        gap = max(gaps[p[0]] for p in prepared)
        # The 460,000 starts of the bench day need no look when the steps alone keep
        # them apart (0.025 s).
        if not self._spaced_by_steps(routine, prepared) and (
            min(map(sub, starts[1:], starts), default=gap) < gap
        ):
            return False
        return end is None or not starts or self.t - starts[-1] >= gap

    def _spaced_by_steps(self, routine: StepRoutine, prepared: list[_Prepared]) -> bool:
        """Whether every step is one command and none is shorter than the spacing.

        Two starts in a row are then a whole step apart, at least its shortest (its
        dwell less the jitter), so no two are closer than the spacing, whatever the
        draws: nothing moves, and every row is where the timeline puts it.
        """
        if not all(p[0] >= 0 and not p[1] and p[2] < 0 for p in prepared):
            return False
        gaps = self.rows.gaps_on(self.site, self.camera.bus)
        gap = max(gaps[p[0]] for p in prepared)
        jitter = ms(routine.jitter)
        least = min((p[3] + (max(0, p[4] - jitter) if p[5] else p[4]) for p in prepared), default=0)
        return least >= gap

    def _rows(
        self,
        prepared: list[_Prepared],
        order: list[int],
        rounds_of: list[int],
        starts: list[int],
        ends: list[int],
    ) -> list[Event]:
        """The camera's rows in time order: at one instant a Stop / OFF ends a step
        before the next step's command (closes first, then starts, then a step's more
        commands, by a stable sort)."""
        rows: list[Event] = []
        camera = repeat(self.index)
        present = (-1).__lt__  # a command-table index, not -1 (none)
        closes_of = [p[2] for p in prepared]
        if any(map(present, closes_of)):
            closes = list(map(closes_of.__getitem__, order))
            closing = zip(ends, camera, closes, order, rounds_of, strict=False)
            rows.extend(compress(closing, map(present, closes)))
        firsts_of = [p[0] for p in prepared]
        firsts = list(map(firsts_of.__getitem__, order))
        starting = zip(starts, camera, firsts, order, rounds_of, strict=False)
        if all(map(present, firsts_of)):
            rows.extend(starting)
        else:
            rows.extend(compress(starting, map(present, firsts)))
        for step, (_, more, *_) in enumerate(prepared):
            for extra in more:
                rows.extend(
                    (start, self.index, extra, step, rnd)
                    for start, index, rnd in zip(starts, order, rounds_of, strict=True)
                    if index == step
                )
        rows.sort(key=_first)
        return rows

    def _spaced(
        self, rows: list[Event], spans: list[SpanRow], limit: int, free: int = -_NEVER
    ) -> tuple[list[Event], list[SpanRow]]:
        """``rows`` (in time order) and ``spans`` with the spacing of one address kept
        (see the module docstring); the end position's span follows its command.
        ``free``: the soonest the first row may go (rows before these went already)."""
        gaps = self.rows.gaps_on(self.site, self.camera.bus)
        times = list(map(_first, rows))
        if (not times or times[0] >= free) and all(
            map(le, map(gaps.__getitem__, map(_third, rows)), map(sub, times[1:], times))
        ):
            return rows, spans
        planned = {(rnd, step): (start, end) for start, end, _, step, rnd in spans}
        rows, left_out = _space(rows, gaps, planned, limit, free)
        first_at: dict[tuple[int, int], int] = {}
        for row in rows:
            first_at.setdefault((row[4], row[3]), row[0])
        moved: list[SpanRow] = []
        for start, end, camera, step, rnd in spans:
            key = (rnd, step)
            if key in left_out:
                continue
            # A step starts when its first command goes; it still ends when planned.
            begin = first_at.get(key, start)
            moved.append((begin, begin if step == END_STEP else end, camera, step, rnd))
        if rows:
            self.t = max(self.t, rows[-1][0])
        return rows, moved

    def _emit(self, rows: list[Event], spans: list[SpanRow]) -> None:
        if self.times is None:
            # Spans by start, as the plan's merged rows have them (stable: the end
            # position's after the step it shares an instant with).
            self.out = CameraRows.of(rows, sorted(spans, key=_first))
            return
        assert self.stops is not None
        stops = self.rows.stop_indexes()
        self.times.extend(map(_first, rows))
        self.stops.extend(row[0] for row in rows if row[2] in stops)

    def _prepare(self, routine: StepRoutine, step: Step) -> _Prepared:
        starts, close, transit, dwell, jittered = self._step(routine, step)
        index = self.rows.command
        numbers = [index(c) for c in starts]
        return (
            numbers[0] if numbers else -1,
            tuple(numbers[1:]),
            -1 if close is None else index(close),
            transit,
            dwell,
            jittered,
            isinstance(close, Stop),
        )

    def _step(
        self, routine: StepRoutine, step: Step
    ) -> tuple[tuple[Command, ...], Command | None, int, int, bool]:
        """What a step does on this camera, worked out once (commands are values)."""
        match step:
            case GotoStep():
                transit = step.transit if step.transit is not None else None
                transit_ms = ms(transit if transit is not None else self.site.transit_of(self.name))
                dwell = ms(step.dwell if step.dwell is not None else routine.dwell)
                starts: tuple[Command, ...] = (GotoPreset(self._preset(step.goto)),)
                return starts, None, transit_ms, dwell, bool(routine.jitter)
            case PatrolStep():
                return (RunPatrol(step.patrol),), Stop(), 0, ms(step.for_), False
            case AutopanStep():
                return (Autopan(),), Stop(), 0, ms(step.autopan), False
            case MoveStep():
                return self._move(step), Stop(), 0, ms(step.for_), False
            case WashStep() | WiperStep() | LightsStep() | AuxStep():
                number = self._aux(step.output)
                return (AuxOn(number),), AuxOff(number), 0, ms(step.duration), False
            case WaitStep():
                return (), None, 0, ms(step.wait), False
        raise AssertionError(step)  # pragma: no cover - the union is closed

    def _end(self, routine: StepRoutine) -> int | None:
        """The end position's go-to (a command-table index), None if there is none."""
        end = routine.end
        if end == "stay":
            return None
        if isinstance(end, int):
            preset, label = end, f"end: goto {end}"
        else:
            if self.camera.home is None:
                if end == "return":
                    return None  # nothing to fall back to; the engine hands the camera back
                raise TourError(f"{routine.name}: camera {self.name} has no home preset")
            preset = self.camera.home
            label = f"end: {end} (goto {preset})"
        self.end_label = label
        return self.rows.command(GotoPreset(preset))

    # -- resolution against the camera ------------------------------------------------

    def _preset(self, ref: int | str) -> int:
        if isinstance(ref, int):
            return ref
        preset = self.camera.home if ref == "home" else self.camera.wash_preset
        if preset is None:
            field = "home" if ref == "home" else "wash_preset"
            raise TourError(f"{self.routine.name}: camera {self.name} has no {field}")
        return preset

    def _aux(self, ref: int | str) -> int:
        number = self.camera.aux_number(ref)
        if number is None:
            raise TourError(f"{self.routine.name}: camera {self.name} has no {ref!r} output")
        return number

    def _move(self, step: MoveStep) -> tuple[Command, ...]:
        axes = {type(DIRECTIONS[word]).__name__.lower(): DIRECTIONS[word] for word in step.move}
        both = step.speed if step.speed is not None else DEFAULT_SPEED
        move = Move(
            pan=axes.get("pan"),  # type: ignore[arg-type]
            tilt=axes.get("tilt"),  # type: ignore[arg-type]
            zoom=axes.get("zoom"),  # type: ignore[arg-type]
            focus=axes.get("focus"),  # type: ignore[arg-type]
            iris=axes.get("iris"),  # type: ignore[arg-type]
            pan_speed=step.pan_speed if step.pan_speed is not None else both,
            tilt_speed=step.tilt_speed if step.tilt_speed is not None else both,
        )
        if step.zoom_speed is not None:
            return (ZoomLensSpeed(step.zoom_speed), move)
        return (move,)


def _space(
    rows: list[Event],
    gaps: list[int],
    planned: dict[tuple[int, int], tuple[int, int]],
    limit: int,
    free: int = -_NEVER,
) -> tuple[list[Event], set[tuple[int, int]]]:
    """One camera's ``rows`` (in time order) moved apart by ``gaps`` (ms after each
    command, by table index), none past ``limit``; and the steps left out, as
    ``(round, step)``. ``planned`` is each step's planned ``(start, end)``.

    Forward, each command goes at its time or the spacing after the one before,
    whichever is later (a step pushed past its planned end is left out). If that puts
    the last past the limit, commands are pulled back from it, each to the spacing
    before the next, as far as they need; a step that would so start before its
    planned start is left out, and the camera is spaced again without it.
    """
    pulled_out: set[tuple[int, int]] = set()
    while True:
        out, left_out = _forward(rows, gaps, planned, pulled_out, free)
        culprit = _pull_back(out, gaps, planned, limit)
        if culprit is None:
            return out, left_out | pulled_out
        pulled_out.add(culprit)


def _forward(
    rows: list[Event],
    gaps: list[int],
    planned: dict[tuple[int, int], tuple[int, int]],
    skip: set[tuple[int, int]],
    free: int = -_NEVER,  # the soonest the next command may go
) -> tuple[list[Event], set[tuple[int, int]]]:
    out: list[Event] = []
    left_out: set[tuple[int, int]] = set()
    current: tuple[int, int] | None = None
    for row in rows:
        t, _, which, step, rnd = row
        key = (rnd, step)
        if key in skip or key in left_out:
            continue
        if key != current:
            current = key
            if step != END_STEP and free > planned[key][1]:
                left_out.add(key)
                continue
        if t < free:
            t = free
            out.append((t, row[1], which, step, rnd))
        else:
            out.append(row)
        free = t + gaps[which]
    return out, left_out


def _pull_back(
    out: list[Event], gaps: list[int], planned: dict[tuple[int, int], tuple[int, int]], limit: int
) -> tuple[int, int] | None:
    """Pull the tail of ``out`` back within ``limit`` (in place); the step that would
    have to start before its planned start, or None."""
    cap = limit
    for index in range(len(out) - 1, -1, -1):
        t, camera, which, step, rnd = out[index]
        if index < len(out) - 1:
            cap = out[index + 1][0] - gaps[which]
        if t <= cap:
            return None
        if step != END_STEP and cap < planned[(rnd, step)][0]:
            return (rnd, step)
        out[index] = (cap, camera, which, step, rnd)
    return None


def _timeline(
    routine: StepRoutine,
    prepared: list[_Prepared],
    *,
    lead: int,
    stop_at: int,
    last_round: int,
    rng: random.Random | None,
    skip_to: int | None = None,
) -> tuple[list[int], list[int], list[int], list[int]]:
    """Which step runs in which round, and when each starts and ends (ms): the whole
    of :func:`_timeline_chunks` (from about ``skip_to`` on, given one)."""
    chunks = _timeline_chunks(
        routine,
        prepared,
        lead=lead,
        stop_at=stop_at,
        last_round=last_round,
        rng=rng,
        skip_to=skip_to,
    )
    # Most windows are one chunk (50,000 steps): that one is the whole, as it is.
    order, rounds_of, starts, ends = next(chunks, ([], [], [], []))
    for chunk in chunks:
        order.extend(chunk[0])
        rounds_of.extend(chunk[1])
        starts.extend(chunk[2])
        ends.extend(chunk[3])
    return order, rounds_of, starts, ends


def _timeline_chunks(
    routine: StepRoutine,
    prepared: list[_Prepared],
    *,
    lead: int,
    stop_at: int,
    last_round: int,
    rng: random.Random | None,
    horizon: int | None = None,
    skip_to: int | None = None,
) -> Iterator[tuple[list[int], list[int], list[int], list[int]]]:
    """The timeline a chunk of whole rounds at a time: ``(order, rounds_of, starts,
    ends)`` of the chunk's steps, in time order.

    Rounds are drawn a chunk at a time (enough to fill the window at the shortest
    round length, or ``horizon`` ms of it), then summed and cut at the close by C-level
    accumulate and bisect rather than a Python loop per step. Within a round the
    shuffle is drawn first, then each dwell's jitter in step order, so the draws, and
    the plan, are the same whatever the chunks: a plan's first hour is the same
    whatever the window's length, and a plan streamed a chunk at a time is the plan
    compiled at once.
    """
    count = len(prepared)
    transits = [p[3] for p in prepared]
    dwells = [p[4] for p in prepared]
    jittered = [p[5] for p in prepared]
    fixed = [t + d for t, d in zip(transits, dwells, strict=True)]
    jitter = ms(routine.jitter)
    spread = 2 * jitter + 1
    draw = rng.random if rng is not None else _no_draw
    shortest = sum(
        t + (max(0, d - jitter) if j else d)
        for t, d, j in zip(transits, dwells, jittered, strict=True)
    )
    # When every step's dwell is jittered and at least the jitter, a length is
    # ``fixed - jitter + int(draw() * spread)`` with no clamp at zero: the draws and
    # sums then run as C-level maps (the same draws in the same order, so the same
    # plan), a third of the cost of a comprehension per step.
    mapped = bool(jitter) and all(jittered) and all(d >= jitter for d in dwells)
    lows = [f - jitter for f in fixed]
    # Only a random order draws from the stream; other orders let a whole chunk's
    # jitter be drawn at once.
    whole_chunk = mapped and not (routine.random and count > 1)
    # An order every round runs in (forward, backward, one step) lets a chunk's picks,
    # rounds and lengths be built whole by C-level repeats rather than a round at a
    # time: the loop per round was 0.03 s of the bench day's 0.11 s of timeline
    # (cProfile).
    same = _same_order(routine, count)
    if same is not None:
        lows_in_order = [lows[i] for i in same]
        fixed_in_order = [fixed[i] for i in same]
    t, rnd = lead, 0
    if skip_to is not None and same is not None:
        # Rounds that end before ``skip_to`` however long their draws make them are
        # summed, not listed: the same draws in the same order, so the rounds after
        # them are the whole timeline's. At least one round is left to list, so the
        # last start and the end are the whole timeline's too.
        longest = sum(
            low + spread - 1 if j else f for low, f, j in zip(lows, fixed, jittered, strict=True)
        )
        skipped = (min(skip_to, stop_at) - lead - 1) // longest if longest > 0 else 0
        skipped = max(0, min(skipped, last_round - 1))
        if skipped:
            t += _rounds_length(
                same,
                skipped,
                lows=lows,
                fixed=fixed,
                jittered=jittered,
                draw=draw,
                jitter=jitter,
                mapped=mapped,
                dwells=dwells,
                transits=transits,
            )
            rnd = skipped
    while rnd < last_round and t < stop_at:
        span = stop_at - t if horizon is None else min(stop_at - t, horizon)
        wanted = span // shortest + 1 if shortest and stop_at != _NEVER else 1
        if horizon is not None and shortest and stop_at == _NEVER:
            wanted = horizon // shortest + 1
        chunk = max(1, min(wanted, last_round - rnd, _CHUNK_STEPS // count))
        lengths: Iterable[int]
        picked_all: list[int]
        rounds_of: list[int]
        each: list[int]
        if same is not None:
            # The draws in the same order as a round at a time: round by round, and
            # within a round in the order the steps run.
            picked_all = same * chunk
            rounds_of = list(
                chain.from_iterable(map(repeat, range(rnd, rnd + chunk), repeat(count)))
            )
            if mapped:
                lengths = _jittered_in_order(lows_in_order * chunk, draw, spread)
            elif jitter:
                lengths = [
                    transits[i] + max(0, dwells[i] + int(draw() * spread) - jitter)
                    if jittered[i]
                    else fixed[i]
                    for i in picked_all
                ]
            else:
                lengths = fixed_in_order * chunk
        else:
            picked_all, rounds_of, each = [], [], []
            for r in range(rnd, rnd + chunk):
                picked = _order(routine, r, count, rng)
                picked_all.extend(picked)
                rounds_of.extend([r] * len(picked))
                if whole_chunk:
                    continue
                if mapped:
                    each.extend(_jittered(lows, picked, draw, spread))
                elif jitter:
                    each.extend(
                        [
                            transits[i] + max(0, dwells[i] + int(draw() * spread) - jitter)
                            if jittered[i]
                            else fixed[i]
                            for i in picked
                        ]
                    )
                else:
                    each.extend(map(fixed.__getitem__, picked))
            lengths = _jittered(lows, picked_all, draw, spread) if whole_chunk else each
        marks = list(accumulate(lengths, initial=t))
        last = marks[-1]
        if last == t:
            raise TourError(f"{routine.name}: a round of steps takes no time")
        # Steps that start before the close run; the last of them is cut at it.
        taken = bisect_left(marks, stop_at, 0, len(picked_all))
        whole = taken == len(picked_all)
        del rounds_of[taken:], picked_all[taken:]
        cut = marks[1 : taken + 1]
        del marks[taken:]  # the starts
        if cut and cut[-1] > stop_at:
            cut[-1] = stop_at
        yield picked_all, rounds_of, marks, cut
        if not whole:
            return
        t = last
        rnd += chunk


def _jittered(
    lows: list[int], picked: Sequence[int], draw: Callable[[], float], spread: int
) -> list[int]:
    """``lows[i] + int(draw() * spread)`` for each ``i`` of ``picked``, in order.

    ``floor`` is ``int`` here (the product is never negative) and a little quicker;
    the spread as a float is the very conversion ``draw() * spread`` makes. A list
    comprehension (Python 3.11) beat a chain of C-level maps for this: 41 ms against
    53 ms for the bench day's 460,000 steps (timeit, best of 5).
    """
    scale = float(spread)
    return [lows[i] + floor(draw() * scale) for i in picked]


def _rounds_length(
    order: list[int],
    rounds: int,
    *,
    lows: list[int],
    fixed: list[int],
    jittered: list[bool],
    transits: list[int],
    dwells: list[int],
    jitter: int,
    mapped: bool,
    draw: Callable[[], float],
) -> int:
    """How long ``rounds`` rounds of the steps in ``order`` last (ms), drawing as
    listing them would."""
    spread = 2 * jitter + 1
    if mapped:
        products = map(mul, starmap(draw, repeat((), rounds * len(order))), repeat(float(spread)))
        drawn: Iterator[int] = map(floor, products)
        return sum(lows[i] for i in order) * rounds + sum(drawn)
    if jitter:
        return sum(
            transits[i] + max(0, dwells[i] + int(draw() * spread) - jitter)
            if jittered[i]
            else fixed[i]
            for i in chain.from_iterable(repeat(order, rounds))
        )
    return sum(fixed[i] for i in order) * rounds


def _jittered_in_order(lows: list[int], draw: Callable[[], float], spread: int) -> list[int]:
    """:func:`_jittered` of the steps in the order of ``lows`` (one a step)."""
    scale = float(spread)
    return [low + floor(draw() * scale) for low in lows]


def _same_order(routine: StepRoutine, count: int) -> list[int] | None:
    """The order of the steps in every round, or None if it changes (random, alternate)."""
    if count < 2:
        return list(range(count))
    if routine.random or routine.direction == "alternate":
        return None
    return list(_order(routine, 0, count, None))


def _no_draw() -> float:
    raise AssertionError("a routine without random order or jitter drew a number")


def _order(routine: StepRoutine, rnd: int, count: int, rng: random.Random | None) -> Sequence[int]:
    if count < 2:
        return range(count)
    if routine.random:
        assert rng is not None
        return rng.sample(range(count), count)
    if routine.direction == "backward":
        return range(count - 1, -1, -1)
    if routine.direction == "alternate" and rnd % 2:
        # Turning round: the step just run is not run twice in a row.
        return range(count - 2, -1, -1)
    if routine.direction == "alternate" and rnd:
        return range(1, count)
    return range(count)
