"""PURE: whether each bus's busiest second fits its line, by rounds and spans, not frames.

Counting every frame of every plan grows with the window (a dusk-to-dawn over-commit
took minutes to refuse). This module bounds instead, and counts only where the bound
cannot decide:

1. **A rate per camera** (:func:`camera_rate`), from a routine's steps alone: the most
   frames it can send one camera in any second while it runs (``body``), the most at
   the instant it ends (``tail``: the end position, or a cut step's Stop / OFF), and
   all it can send in one run when that is finite (``total``). Two bounds, the lower
   kept:

   - *spacing*: commands to one address are at least their
     :func:`~scheduler.tour.compiler.address_spacing` apart, so in ``W`` ms the
     frames (a Stop counted ``STOP_COPIES`` times) are at most
     ``floor((W - 1) * max(frames / spacing)) + the most frames of one command``;
   - *steps*: frames fall at step boundaries, which are at least the shortest step
     apart (a jittered dwell at its shortest). A boundary's commands are spread by
     at most their spacings ``S`` (later by the spacing, earlier by the pull-back at
     a close), so when the shortest step is at least ``2 S`` a second meets at most
     ``(W - 1 + 2 S) // shortest + 1`` boundaries, each with at most the most
     frames a step's close and the next step's start send, and the close of a step
     cut short (the one boundary closer than the shortest step).

2. **A sweep per bus** (:func:`bus_bounds`): every camera a run holds is an interval
   (its extents, as the overlap check has them) weighted by its rate; the sum over
   the intervals that meet a second bounds that second. Where it is within the
   line's capacity, so is every second there: most sites stop here, with no plan
   compiled.

3. **An exact look** (:func:`exact_peak`) only where the bound is over, and first only
   over :data:`STRETCH` of it (the first seconds where it is over are those after the
   stagger, when every camera has started): the runs there are compiled up to a cut a
   little after the stretch. Frames before the cut are those of the whole run but for
   the pull-back at a close, which reaches back only through commands the spacing
   pushed together; a run is compiled to two cuts and its frames taken only if both
   agree, else the whole run is compiled. An over-commit is refused from the first
   stretch; only a bound that was loose everywhere walks the rest.
"""

from __future__ import annotations

from bisect import bisect_left
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, replace
from datetime import UTC, datetime, timedelta
from functools import cached_property
from itertools import repeat
from math import ceil

from scheduler.protocol import GotoPreset, Stop
from scheduler.tour.calendar import Occurrence
from scheduler.tour.compiler import (
    TAIL_SPACINGS,
    FrameTimes,
    address_spacing,
    camera_extents,
    frame_times,
)
from scheduler.tour.fields import ms
from scheduler.tour.model import (
    AutopanStep,
    AuxStep,
    Bundle,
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
from scheduler.tour.timeline import LOAD_WINDOW_S, STOP_COPIES, busiest, running

__all__ = [
    "MARGIN",
    "STRETCH",
    "BusBound",
    "Peak",
    "Rate",
    "bus_bounds",
    "bus_peaks",
    "camera_rate",
    "exact_peak",
]

WINDOW_MS = round(LOAD_WINDOW_S * 1000)
#: How much of a stretch where the bound is over is counted exactly first.
STRETCH = timedelta(minutes=1)
#: How far past a stretch its runs are compiled (and twice that, to compare).
MARGIN = timedelta(minutes=1)
_SHIFT = 20
_MASK = (1 << _SHIFT) - 1
_NEVER = 1 << 62


@dataclass(frozen=True)
class Rate:
    """The most frames one routine can send one camera: in any second while it runs
    (``body``), from the instant it ends to ``tail_ms`` after (``tail``: a run its
    rounds end, not a close, may push its last commands past its last span), and in
    all (``total``, None when the run's length bounds it instead)."""

    body: int
    tail: int
    tail_ms: int
    total: int | None


def _ms_up(seconds: float) -> int:
    # The compiler's grid: whole ms rounded up, to the microsecond first.
    return ceil(round(seconds * 1_000_000) / 1000)


def camera_rate(site: Site, routine: Routine, camera: str, window_ms: int = WINDOW_MS) -> Rate:
    """The :class:`Rate` of ``routine`` on ``camera`` (see the module docstring)."""
    cam = site.cameras[camera]
    bus = site.buses.get(cam.bus) if cam.bus is not None else None
    plain = _ms_up(address_spacing(bus, GotoPreset(1)))
    stop = _ms_up(address_spacing(bus, Stop()))
    if isinstance(routine, RelayJob):
        # One ON, one OFF; after a trigger, the OFF may wait out a spacing.
        held = routine.schedule.kind != "trigger"
        return Rate(body=2, tail=1, tail_ms=0 if held else plain, total=2)
    end = 0 if routine.end == "stay" else 1
    # Per step: (shortest length ms, start frames, start spacing ms, close frames,
    # close spacing ms).
    shapes = [_shape(site, routine, step, camera, plain=plain, stop=stop) for step in routine.steps]
    weights = [(1, plain)]
    if any(s[3] == STOP_COPIES and s[4] == stop for s in shapes):
        weights.append((STOP_COPIES, stop))
    spacing = max((window_ms - 1) * w // gap for w, gap in weights) + max(w for w, _ in weights)
    starts = max(s[1] for s in shapes)
    closes = max(s[3] for s in shapes)
    spread = max(s[2] for s in shapes) + max(s[4] for s in shapes)
    shortest = min(s[0] for s in shapes)
    body = spacing
    if shortest > 0 and shortest >= 2 * spread:
        boundaries = (window_ms - 1 + 2 * spread) // shortest + 1
        # A step cut short (at a close, or a repeat's end) closes at one more boundary,
        # anywhere after the last: its close, pulled back before the end position.
        cut = routine.schedule.kind != "trigger" or not isinstance(routine.repeat, int)
        body = min(body, boundaries * (starts + closes) + (closes if cut else 0))
    per_round = sum(s[1] + s[3] for s in shapes)
    total = routine.repeat * per_round + end if isinstance(routine.repeat, int) else None
    if routine.schedule.kind != "trigger" and routine.repeat == "forever":
        # Held to its window's close, where only one frame can fall: the end position,
        # or a cut step's close.
        return Rate(body=body, tail=max(end, closes), tail_ms=0, total=total)
    # Ending with its rounds, not at a close, a last step's commands may come after
    # its planned end, and the end position after them (the compiler's TAIL_SPACINGS).
    return Rate(
        body=body,
        tail=starts + closes + end,
        tail_ms=TAIL_SPACINGS * max(plain, stop),
        total=total,
    )


def _shape(
    site: Site, routine: StepRoutine, step: Step, camera: str, *, plain: int, stop: int
) -> tuple[int, int, int, int, int]:
    match step:
        case GotoStep():
            transit = ms(step.transit if step.transit is not None else site.transit_of(camera))
            dwell = ms(step.dwell if step.dwell is not None else routine.dwell)
            return transit + max(0, dwell - ms(routine.jitter)), 1, plain, 0, 0
        case PatrolStep():
            return ms(step.for_), 1, plain, STOP_COPIES, stop
        case AutopanStep():
            return ms(step.autopan), 1, plain, STOP_COPIES, stop
        case MoveStep():
            count = 2 if step.zoom_speed is not None else 1  # a zoom speed before the move
            return ms(step.for_), count, count * plain, STOP_COPIES, stop
        case WashStep() | WiperStep() | LightsStep() | AuxStep():
            return ms(step.duration), 1, plain, 1, plain
        case WaitStep():
            return ms(step.wait), 0, 0, 0, 0
    raise AssertionError(step)  # pragma: no cover - the union is closed


# --- the sweep -----------------------------------------------------------------------


@dataclass(frozen=True)
class BusBound:
    """One bus over ``[start, end)``: where the bound on a second is over its line's
    ``capacity`` frames, as the windows' starts (epoch ms, half-open), and the runs
    that may send frames there."""

    bus: str
    capacity: int
    bound: int
    over: tuple[tuple[int, int], ...]
    runs: tuple[tuple[Routine, Occurrence], ...]

    @cached_property
    def reach(self) -> tuple[tuple[int, int], ...]:
        """Per run, the epoch ms it starts at and the latest it may send a frame at
        (a trigger run's end is not known without compiling it: any time)."""
        return tuple(
            (epoch_ms(o.start), _NEVER if o.end is None else epoch_ms(o.end)) for _, o in self.runs
        )

    def meeting(self, lo_ms: int, hi_ms: int) -> list[tuple[Routine, Occurrence]]:
        """The runs that may send frames in ``[lo_ms, hi_ms)``."""
        return [
            run
            for run, (first, last) in zip(self.runs, self.reach, strict=True)
            if first < hi_ms and last >= lo_ms
        ]


def window_capacity(capacity_fps: float) -> int:
    """Frames the line carries in one load window (120 in a second at 9600 8N1)."""
    return int(capacity_fps * LOAD_WINDOW_S + 1e-9)


def bus_bounds(bundle: Bundle, start: datetime, end: datetime) -> list[BusBound]:
    """Per bus (in the site's order), the bound on its busiest second over
    ``[start, end)`` and the stretches where the bound is over its capacity."""
    site = bundle.site
    lo_ms, hi_ms = epoch_ms(start), epoch_ms(end)
    window = WINDOW_MS
    # Per bus: sweep events (window start ms, weight change) and the runs involved.
    events: dict[str, list[tuple[int, int]]] = {name: [] for name in site.buses}
    runs: dict[str, list[tuple[int, int, int]]] = {name: [] for name in site.buses}
    found = running(bundle, start, end)
    # A rate comes from the routine's steps, the camera's bus and its transit alone:
    # the bench site's 96 cameras alike had 192 rates worked out, 0.025 s of 0.14 s.
    rates: dict[tuple[str, str | None, timedelta], Rate] = {}
    extents_of: dict[tuple[str, timedelta | None], dict[str, tuple[float, float]]] = {}
    for number, (routine, occurrence) in enumerate(found):
        repeatable = isinstance(routine, RelayJob) or not (routine.random or routine.jitter)
        key = (routine.name, occurrence.duration)
        extents = extents_of.get(key) if repeatable else None
        if extents is None:
            extents = camera_extents(site, routine, occurrence)
            if repeatable:
                extents_of[key] = extents
        base = epoch_ms(occurrence.start)
        for camera, (first_s, last_s) in extents.items():
            bus = site.cameras[camera].bus
            if bus not in events:
                continue
            alike = (routine.name, bus, site.transit_of(camera))
            rate = rates.get(alike)
            if rate is None:
                rate = rates[alike] = camera_rate(site, routine, camera, window)
            first, last = base + round(first_s * 1000), base + round(last_s * 1000)
            spans: list[tuple[int, int, int]]  # inclusive frame times, weight
            if rate.total is not None and rate.total <= rate.body + rate.tail:
                spans = [(first, last + rate.tail_ms, rate.total)]
            else:
                spans = [(first, last - 1, rate.body), (last, last + rate.tail_ms, rate.tail)]
            mine = events[bus]
            for first_due, last_due, weight in spans:
                a, b = max(first_due, lo_ms), min(last_due, hi_ms - 1)  # due in the range
                if a > b or weight <= 0:
                    continue
                # The windows [t, t + W) that meet [a, b]: a - W < t <= b.
                mine.append((a - window + 1, weight))
                mine.append((b + 1, -weight))
                runs[bus].append((a - window + 1, b + 1, number))
    out: list[BusBound] = []
    for name, changes in events.items():
        capacity = window_capacity(site.buses[name].capacity_fps)
        over, bound = _over(changes, capacity)
        # The stretches do not overlap and come in order: the last that opens before
        # a run's interval closes is the only one that can meet it.
        opens = [lo for lo, _ in over]
        involved: set[int] = set()
        for a, b, n in runs[name]:
            at = bisect_left(opens, b) - 1
            if at >= 0 and over[at][1] > a:
                involved.add(n)
        out.append(BusBound(name, capacity, bound, over, tuple(found[n] for n in sorted(involved))))
    return out


def _over(changes: list[tuple[int, int]], capacity: int) -> tuple[tuple[tuple[int, int], ...], int]:
    """The half-open stretches where the running sum of ``changes`` is over
    ``capacity``, and the sum's peak."""
    changes.sort()
    total = peak = 0
    over: list[tuple[int, int]] = []
    opened: int | None = None
    index, count = 0, len(changes)
    while index < count:
        at = changes[index][0]
        while index < count and changes[index][0] == at:
            total += changes[index][1]
            index += 1
        peak = max(peak, total)
        if total > capacity and opened is None:
            opened = at
        elif total <= capacity and opened is not None:
            over.append((opened, at))
            opened = None
    return tuple(over), peak


# --- the exact look ------------------------------------------------------------------


@dataclass(frozen=True)
class Peak:
    """The fullest load window of a bus among the frames counted: ``frames`` in the
    window from ``at``, and the routines with frames in it, most first."""

    bus: str
    frames: int
    at: datetime | None
    sources: tuple[str, ...]


def exact_peak(
    bundle: Bundle, bus: str, runs: Iterable[tuple[Routine, Occurrence]], lo_ms: int, hi_ms: int
) -> Peak:
    """The busiest window of ``bus`` among the frames due in ``[lo_ms, hi_ms)``
    (epoch ms) of ``runs``, each compiled no further than it must be."""
    site = bundle.site
    sources: list[str] = []
    index_of: dict[str, int] = {}
    items: list[int] = []
    for routine, occurrence in runs:
        source = index_of.setdefault(routine.name, len(index_of))
        if source == len(sources):
            sources.append(routine.name)
        times, base = _times_before(site, routine, occurrence, hi_ms, since_ms=lo_ms)
        for name, due, stops in zip(times.camera_names, times.times, times.stops, strict=True):
            if site.cameras[name].bus != bus:
                continue
            low, high = lo_ms - base, hi_ms - base
            for part in (due, *repeat(stops, STOP_COPIES - 1)):
                kept = part[bisect_left(part, low) : bisect_left(part, high)]
                items.extend([(base + t) << _SHIFT | source for t in kept])
    items.sort()
    frames, first = busiest(items, WINDOW_MS, _SHIFT)
    if not items:
        return Peak(bus, 0, None, ())
    counts = Counter(event & _MASK for event in items[first : first + frames])
    ranked = tuple(sources[i] for i, _ in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))
    return Peak(bus, frames, datetime.fromtimestamp((items[first] >> _SHIFT) / 1000, UTC), ranked)


def _times_before(
    site: Site, routine: Routine, occurrence: Occurrence, hi_ms: int, *, since_ms: int
) -> tuple[FrameTimes, int]:
    """The frame times of a run from ``since_ms`` on, correct before ``hi_ms``: compiled
    to a cut after it when both of two cuts agree there (see the module docstring),
    else whole.

    A run that began long before ``since_ms`` skips what it can of its rounds before
    (:func:`~scheduler.tour.compiler.frame_times`): to count one second at the bench
    day's close, listing the day's frames of 96 cameras took 0.16 s, drawing them
    alone takes 0.05 s.
    """
    base = epoch_ms(occurrence.start)
    margin = ms(MARGIN)
    since = since_ms - base
    if occurrence.end is None or epoch_ms(occurrence.end) <= hi_ms + 2 * margin:
        return frame_times(site, routine, occurrence, since_ms=since), base
    near, far = (
        frame_times(
            site, routine, replace(occurrence, end=_instant(hi_ms + k * margin)), since_ms=since
        )
        for k in (1, 2)
    )
    if _before(near, hi_ms - base) == _before(far, hi_ms - base):
        return near, base
    return frame_times(site, routine, occurrence, since_ms=since), base


def _before(times: FrameTimes, limit: int) -> list[tuple[list[int], list[int]]]:
    return [
        (due[: bisect_left(due, limit)], stops[: bisect_left(stops, limit)])
        for due, stops in zip(times.times, times.stops, strict=True)
    ]


def bus_peaks(bundle: Bundle, start: datetime, end: datetime) -> list[tuple[BusBound, Peak]]:
    """Per bus whose bound is over its capacity somewhere in ``[start, end)``, the
    bound and a window over capacity (the busiest of the first stretch looked at
    that has one), or the busiest window where the bound was over if none is."""
    lo_ms, hi_ms = epoch_ms(start), epoch_ms(end)
    out: list[tuple[BusBound, Peak]] = []
    for bound in bus_bounds(bundle, start, end):
        if not bound.over:
            continue
        looks = [_cheapest(bound, lo_ms, hi_ms), *bound.over]
        best: Peak | None = None
        looked: set[tuple[int, int]] = set()
        for look_lo, look_hi in looks:
            # Frames of the windows that start in the look: up to a window after it.
            a, b = max(lo_ms, look_lo), min(hi_ms, look_hi + WINDOW_MS - 1)
            if (a, b) in looked:
                # A stretch no longer than STRETCH is its own cheapest look: counting it
                # again took 0.17 s of the 0.43 s of validating the bench site from
                # 13:17 (its close in range: a whole day's plan compiled, twice).
                continue
            looked.add((a, b))
            runs = bound.meeting(a, b)
            peak = exact_peak(bundle, bound.bus, runs, a, b)
            if best is None or peak.frames > best.frames:
                best = peak
            if peak.frames > bound.capacity:
                break
        assert best is not None
        out.append((bound, best))
    return out


#: How many places a first look may start at are weighed against each other.
_CANDIDATES = 64


def _cheapest(bound: BusBound, lo_ms: int, hi_ms: int) -> tuple[int, int]:
    """The :data:`STRETCH` where the bound is over whose runs cost least to compile
    that far: each from its start, so a run open since before the range (last night's,
    at ``now``) is dearer than one that opens later in it (tonight's, at dusk)."""
    stretch = ms(STRETCH)
    candidates: set[tuple[int, int]] = set()  # (first window start, its stretch's end)
    for g0, g1 in bound.over:
        candidates.add((g0, g1))
        candidates.update((s, g1) for s, _ in bound.reach if g0 < s < g1)
    options: list[tuple[int, int, int]] = []
    for a, g1 in sorted(candidates)[:_CANDIDATES]:
        b = min(g1, a + stretch)
        lo, hi = max(lo_ms, a), min(hi_ms, b + WINDOW_MS - 1)
        cost = sum(hi - s for s, last in bound.reach if s < hi and last >= lo)
        options.append((cost, a, b))
    _, a, b = min(options)
    return a, b


def epoch_ms(instant: datetime) -> int:
    delta = instant.astimezone(UTC) - datetime(1970, 1, 1, tzinfo=UTC)
    return (delta.days * 86_400 + delta.seconds) * 1000 + delta.microseconds // 1000


def _instant(epoch: int) -> datetime:
    return datetime(1970, 1, 1, tzinfo=UTC) + timedelta(milliseconds=epoch)
