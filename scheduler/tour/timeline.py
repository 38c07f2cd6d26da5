"""PURE: a bundle's plans over a stretch of time, and the load they put on each bus.

:func:`plans` compiles every occurrence of every tour and job that runs at some
instant of ``[start, end)``; :func:`bus_loads` counts the frames each bus must carry
and finds its busiest second. A Stop counts twice, because the arbiter sends every
stop twice (receivers drop a frame with a bad checksum silently, and a missed stop
leaves a head moving). :func:`camera_runs` and :func:`relay_times` say what the
plans do to each camera: when each tour and job drives it, and how long each of its
outputs is on.
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from itertools import accumulate, compress, repeat
from operator import add, floordiv, ge, itemgetter, sub

from scheduler.bus.pacing import DEFAULT_REDUNDANCY
from scheduler.protocol import AuxOff, AuxOn, Stop
from scheduler.tour.calendar import Occurrence, occurrences
from scheduler.tour.compiler import (
    END_STEP,
    FrameSchedule,
    TimedCommand,
    compile_occurrence,
    longest_run,
)
from scheduler.tour.model import Bundle, Routine
from scheduler.tour.schedule import Schedule

__all__ = [
    "LOAD_WINDOW_S",
    "STOP_COPIES",
    "BusLoad",
    "CameraRuns",
    "RelayTime",
    "Row",
    "Tally",
    "arbitrate",
    "bus_loads",
    "busiest",
    "camera_runs",
    "plans",
    "relay_times",
    "rows",
    "running",
    "tally",
]

#: How many times the arbiter sends a stop (its default, which the engine runs).
STOP_COPIES = DEFAULT_REDUNDANCY.get(Stop.kind, 1)
LOAD_WINDOW_S = 1.0
# A trigger job that started before the range may still be running in it: look back
# by its longest run (or a day, if its window bounds it instead).
TRIGGER_LOOKBACK = timedelta(days=1)


def plans(
    bundle: Bundle,
    start: datetime,
    end: datetime,
    *,
    routines: Iterable[Routine] | None = None,
) -> list[FrameSchedule]:
    """Every occurrence running at some instant of ``[start, end)``, compiled."""
    out: list[FrameSchedule] = []
    for routine, occurrence in running(bundle, start, end, routines=routines):
        plan = compile_occurrence(bundle.site, routine, occurrence)
        if plan.end > start or (plan.duration_s == 0 and plan.start >= start):
            out.append(plan)
    return out


def running(
    bundle: Bundle,
    start: datetime,
    end: datetime,
    *,
    routines: Iterable[Routine] | None = None,
) -> list[tuple[Routine, Occurrence]]:
    """Every occurrence that may run at some instant of ``[start, end)``: the windows
    open then, and the triggers back to each job's longest run before ``start``."""
    site = bundle.site
    out: list[tuple[Routine, Occurrence]] = []
    # Routines that share a schedule share its occurrences: worked out once.
    seen: dict[tuple[Schedule, datetime], list[Occurrence]] = {}
    for routine in bundle.routines() if routines is None else routines:
        schedule = routine.schedule
        since = start
        if schedule.kind == "trigger":
            longest = longest_run(site, routine)
            since = start - (TRIGGER_LOOKBACK if longest is None else longest)
        found = seen.get((schedule, since))
        if found is None:
            found = seen[(schedule, since)] = occurrences(schedule, site.place, since, end)
        out.extend((routine, o) for o in found)
    return out


@dataclass(frozen=True)
class Row:
    """One command of a plan at its wall-clock instant (UTC)."""

    due: datetime
    plan: FrameSchedule
    command: TimedCommand


def rows(
    schedules: Iterable[FrameSchedule],
    start: datetime,
    end: datetime,
    *,
    cameras: Sequence[str] | None = None,
) -> list[Row]:
    """The commands of ``schedules`` due in ``[start, end)``, in time order (ties: the
    order of the schedules, then each schedule's own order)."""
    wanted = set(cameras) if cameras is not None else None
    out: list[tuple[datetime, int, int, Row]] = []
    for p_index, plan in enumerate(schedules):
        for c_index, command in enumerate(plan.commands):
            if wanted is not None and command.camera not in wanted:
                continue
            due = plan.due(command)
            if start <= due < end:
                out.append((due, p_index, c_index, Row(due, plan, command)))
    out.sort(key=lambda item: (item[0], item[1], item[2]))
    return [item[3] for item in out]


@dataclass(frozen=True)
class _Hold:
    start: datetime
    end: datetime
    rank: tuple[int, int, datetime]
    plan: FrameSchedule


def _holds(schedules: Sequence[FrameSchedule]) -> dict[str, list[_Hold]]:
    out: dict[str, list[_Hold]] = {}
    for plan in schedules:
        if plan.verbs == ("relay",):
            continue  # a relay schedule switches an output; it does not drive the head
        for camera, (lo, hi) in plan.extents().items():
            rank = (1 if plan.kind == "job" else 0, plan.priority, plan.start)
            out.setdefault(camera, []).append(
                _Hold(
                    plan.start + timedelta(seconds=lo),
                    plan.start + timedelta(seconds=hi),
                    rank,
                    plan,
                )
            )
    return out


def arbitrate(selected: Sequence[Row], schedules: Sequence[FrameSchedule]) -> tuple[list[Row], int]:
    """The rows the engine would send, and how many it holds back.

    A camera has one driver at a time: maintenance jobs over tours, a higher priority
    over a lower, the newer run at a tie. A command is held back while a higher run
    drives its camera, and so is the rest of any step that started meanwhile (the
    lower run resumes at its next step). A job's ``end: return`` goto is dropped when
    a lower run takes the camera back at that moment.
    """
    holds = {camera: _Holds(found) for camera, found in _holds(schedules).items()}
    span_start: dict[tuple[int, str, int, int], datetime] = {}
    for plan in schedules:
        for start, _, camera, step, rnd in plan.span_rows:
            key = (id(plan), plan.camera_names[camera], rnd, step)
            span_start[key] = plan.start + timedelta(milliseconds=start)
    kept: list[Row] = []
    held = 0
    for row in selected:
        command = row.command
        camera_holds = holds.get(command.camera)
        if camera_holds is None:
            kept.append(row)
            continue
        plan = row.plan
        mine = (1 if plan.kind == "job" else 0, plan.priority, plan.start)
        began = span_start.get((id(plan), command.camera, command.tag.round, command.tag.step))
        returning = command.tag.label.startswith("end: return")
        blocked = False
        for hold in camera_holds.covering(row.due):
            if hold.plan is not plan and (hold.rank > mine or returning):
                blocked = True
                break
        if not blocked and began is not None and began != row.due:
            for hold in camera_holds.covering(began):
                if hold.plan is not plan and hold.rank > mine:
                    blocked = True
                    break
        if blocked:
            held += 1
        else:
            kept.append(row)
    return kept, held


class _Holds:
    """One camera's holds, to find those open at an instant without scanning them all
    (a month's preview has a hold per hourly job and a row per command)."""

    def __init__(self, holds: list[_Hold]) -> None:
        self.holds = sorted(holds, key=lambda hold: hold.start)
        self.starts = [hold.start for hold in self.holds]
        # The latest end among the holds up to each index: looking back from an
        # instant, nothing earlier can hold it once this is at or before it.
        self.reach = list(accumulate((hold.end for hold in self.holds), max))

    def covering(self, instant: datetime) -> Iterator[_Hold]:
        """The holds with ``start <= instant < end``, latest start first."""
        index = bisect_right(self.starts, instant) - 1
        while index >= 0 and self.reach[index] > instant:
            hold = self.holds[index]
            if instant < hold.end:
                yield hold
            index -= 1


@dataclass(frozen=True)
class Tally:
    """What one tour or job sends over a stretch, as :func:`arbitrate` would decide it:
    ``sent`` commands kept, ``held`` held back, over ``runs`` runs on ``cameras``."""

    source: str
    kind: str
    runs: int
    cameras: int
    sent: int
    held: int


# A step's commands come no later than this after its span's planned end (the spacing
# of one address pushes them by a few frame slots at most).
_STEP_SLACK_MS = 60_000


def tally(
    selected: Sequence[FrameSchedule],
    schedules: Sequence[FrameSchedule],
    start: datetime,
    end: datetime,
    *,
    cameras: Sequence[str] | None = None,
) -> list[Tally]:
    """Per source (in order of first appearance), the counts of
    ``arbitrate(rows(selected, start, end, cameras=cameras), schedules)``, without a
    row per command: a day of 96 cameras is 465,000 rows, and building, sorting and
    arbitrating them took 4.4 s of a 24-hour preview (cProfile: rows 2.3 s, arbitrate
    2.2 s). Only the commands a higher run's hold can reach are looked at one by one.
    """
    counts: dict[str, list[int]] = {}
    kinds: dict[str, str] = {}
    seen: dict[str, set[str]] = {}
    for due in _due_counts(selected, schedules, start, end, cameras):
        plan, names = due.plan, due.plan.camera_names
        held = sum(map(len, due.blocked.values()))
        row = counts.setdefault(plan.source, [0, 0, 0])
        kinds.setdefault(plan.source, plan.kind)
        row[0] += 1
        row[1] += sum(last - first for first, last in due.ranges.values()) - held
        row[2] += held
        seen.setdefault(plan.source, set()).update(names[c] for c in due.ranges)
    return [
        Tally(source, kinds[source], runs, len(seen[source]), sent, held)
        for source, (runs, sent, held) in counts.items()
    ]


@dataclass(frozen=True)
class CameraRuns:
    """What one tour or job does on one camera over a stretch, as :func:`arbitrate`
    would decide it: ``spans`` holds, per run with commands due in the stretch, when
    its first and last of them are due (kept or held back), by time; of its commands
    ``sent`` are kept and ``held`` held back."""

    camera: str
    source: str
    kind: str
    spans: tuple[tuple[datetime, datetime], ...]
    sent: int
    held: int

    @property
    def runs(self) -> int:
        return len(self.spans)

    @property
    def first(self) -> datetime:
        return self.spans[0][0]

    @property
    def last(self) -> datetime:
        return max(last for _, last in self.spans)


def camera_runs(
    selected: Sequence[FrameSchedule],
    schedules: Sequence[FrameSchedule],
    start: datetime,
    end: datetime,
    *,
    cameras: Sequence[str] | None = None,
) -> list[CameraRuns]:
    """Per camera and source, the commands of ``selected`` due in ``[start, end)``
    counted as :func:`tally` counts them; ordered by camera (in order of first
    appearance), then by the first command due."""
    found: dict[tuple[str, str], list[int]] = {}
    spans: dict[tuple[str, str], list[tuple[int, int]]] = {}
    kinds: dict[str, str] = {}
    for due in _due_counts(selected, schedules, start, end, cameras):
        plan, names = due.plan, due.plan.camera_names
        base = _epoch_ms(plan.start)
        kinds.setdefault(plan.source, plan.kind)
        for camera, (first, last) in due.ranges.items():
            times = plan.rows[camera].times
            held = len(due.blocked.get(camera, ()))
            key = (names[camera], plan.source)
            spans.setdefault(key, []).append((base + times[first], base + times[last - 1]))
            row = found.setdefault(key, [0, 0])
            row[0] += last - first - held
            row[1] += held
    order = {camera: i for i, camera in enumerate(dict.fromkeys(c for c, _ in found))}
    out = [
        CameraRuns(
            camera,
            source,
            kinds[source],
            tuple((_at_ms(lo), _at_ms(hi)) for lo, hi in sorted(spans[(camera, source)])),
            sent,
            held,
        )
        for (camera, source), (sent, held) in found.items()
    ]
    out.sort(key=lambda r: (order[r.camera], r.first, r.source))
    return out


@dataclass(frozen=True)
class _Due:
    """One plan's commands due in a stretch, on the wanted cameras with any:
    ``ranges[camera] = (first, last)``, the slice of its ``rows[camera].times``
    (cameras in the order their first is due), and ``blocked[camera]`` the indexes of
    those :func:`arbitrate` holds back."""

    plan: FrameSchedule
    ranges: dict[int, tuple[int, int]]
    blocked: dict[int, set[int]]


def _due_counts(
    selected: Sequence[FrameSchedule],
    schedules: Sequence[FrameSchedule],
    start: datetime,
    end: datetime,
    cameras: Sequence[str] | None,
) -> Iterator[_Due]:
    wanted = set(cameras) if cameras is not None else None
    lo_us, hi_us = _epoch_us(start), _epoch_us(end)
    holds = _LazyHolds(schedules)
    for plan in selected:
        base = _epoch_us(plan.start)
        lo, hi = _ms_up_from(lo_us - base), _ms_up_from(hi_us - base)
        found: list[tuple[int, int, int, int]] = []
        for camera, rows in enumerate(plan.rows):
            if wanted is not None and plan.camera_names[camera] not in wanted:
                continue
            # A camera's commands are in time order: the stretch is a bisection.
            times = rows.times
            first, last = bisect_left(times, lo), bisect_left(times, hi)
            if first < last:
                found.append((times[first], camera, first, last))
        if not found:
            continue
        found.sort()  # as the plan's merged rows first reach each camera
        ranges = {camera: (first, last) for _, camera, first, last in found}
        blocked = _blocked(plan, ranges, holds, base=base)
        yield _Due(plan, ranges, blocked)


def _rank(plan: FrameSchedule) -> tuple[int, int, datetime]:
    return (1 if plan.kind == "job" else 0, plan.priority, plan.start)


class _LazyHolds:
    """The holds of :func:`arbitrate` (epoch µs), a run's hold on a camera worked out
    only when a lower run on that camera asks for it (a day's tour plan has 460,000
    spans, and nothing on its cameras ranks below it). Each camera's runs are kept in
    rank order, so those above a run are a bisection away: a day of an hourly job on
    96 cameras asked 2,400 times, each over every run on the camera (0.045 s of a
    0.12 s count under cProfile)."""

    def __init__(self, schedules: Sequence[FrameSchedule]) -> None:
        self.ranks = {id(plan): _rank(plan) for plan in schedules}
        on: dict[str, list[tuple[tuple[int, int, datetime], int, FrameSchedule]]] = {}
        for order, plan in enumerate(schedules):
            if plan.verbs == ("relay",):
                continue  # a relay schedule switches an output; it does not drive the head
            for name in plan.camera_names:
                on.setdefault(name, []).append((self.ranks[id(plan)], order, plan))
        self.on_ranks: dict[str, list[tuple[int, int, datetime]]] = {}
        self.on: dict[str, list[FrameSchedule]] = {}
        self.on_starts: dict[str, list[int]] = {}
        for name, runs in on.items():
            runs.sort(key=_first)  # stable: the schedules' order at a tie
            self.on_ranks[name] = [rank for rank, _, _ in runs]
            self.on[name] = [plan for _, _, plan in runs]
            self.on_starts[name] = [_epoch_us(plan.start) for _, _, plan in runs]
        self.holds: dict[tuple[int, str], tuple[int, int] | None] = {}

    def against(
        self, plan: FrameSchedule, camera: str, *, returning: bool, until: int
    ) -> list[tuple[int, int, bool]]:
        """``(start, end, higher)`` of the other runs' holds on ``camera`` that may hold
        back a command of ``plan`` due by ``until`` (epoch µs): those ranked above it,
        and with ``returning`` all, that start by then."""
        mine = self.ranks.get(id(plan)) or _rank(plan)
        runs, starts = self.on.get(camera, []), self.on_starts.get(camera, [])
        above = bisect_right(self.on_ranks.get(camera, []), mine)
        out: list[tuple[int, int, bool]] = []
        for position in range(0 if returning else above, len(runs)):
            other = runs[position]
            if other is plan or starts[position] > until:
                continue
            hold = self._hold(other, camera)
            if hold is not None:
                out.append((*hold, position >= above))
        return out

    def _hold(self, plan: FrameSchedule, camera: str) -> tuple[int, int] | None:
        """When ``plan`` holds ``camera``: its first step to its end position (µs)."""
        key = (id(plan), camera)
        if key not in self.holds:
            rows = plan.rows[plan.camera_names.index(camera)]
            hold = None
            if rows.span_starts:
                base = _epoch_us(plan.start)
                lo, hi = min(rows.span_starts), max(rows.span_ends)
                hold = (base + lo * 1000, base + hi * 1000)
            self.holds[key] = hold
        return self.holds[key]


def _blocked(
    plan: FrameSchedule,
    ranges: dict[int, tuple[int, int]],
    holds: _LazyHolds,
    *,
    base: int,
) -> dict[int, set[int]]:
    """Per camera of ``ranges``, the indexes of its commands ``first:last`` that
    :func:`arbitrate` holds back (cameras with none left out)."""
    out: dict[int, set[int]] = {}
    for camera, (first, last) in ranges.items():
        rows = plan.rows[camera]
        times, steps, rounds = rows.times, rows.steps, rows.rounds
        # A hold that opens after the last command cannot reach it (one that closed
        # before the first still can: a long step may have begun in it).
        latest = base + times[last - 1] * 1000
        returning = plan.end_labels[camera].startswith("end: return")
        blocked: set[int] = set()
        for a_us, b_us, higher in holds.against(
            plan, plan.camera_names[camera], returning=returning, until=latest
        ):
            if a_us > latest:
                continue
            a, b = _ms_up_from(a_us - base), _ms_up_from(b_us - base)  # offsets in [a, b)
            due = range(max(first, bisect_left(times, a)), min(last, bisect_left(times, b)))
            if higher:
                # A command due while a higher run holds the camera.
                blocked.update(due)
                # The rest of a step that started while it held the camera.
                starts = rows.span_starts
                for k in range(bisect_left(starts, a), bisect_left(starts, b)):
                    began, reach = starts[k], rows.span_ends[k] + _STEP_SLACK_MS
                    if reach < times[first]:
                        continue
                    step, rnd = rows.span_steps[k], rows.span_rounds[k]
                    rest = range(
                        max(first, bisect_left(times, began)),
                        min(last, bisect_left(times, reach + 1)),
                    )
                    blocked.update(
                        i
                        for i in rest
                        if steps[i] == step and rounds[i] == rnd and times[i] != began
                    )
            elif returning:
                # The way back of a job is dropped when another run holds the camera.
                blocked.update(i for i in due if steps[i] == END_STEP)
        if blocked:
            out[camera] = blocked
    return out


_first = itemgetter(0)


def _ms_up_from(micros: int) -> int:
    """The first whole-ms offset at or after ``micros``."""
    return -(-micros // 1000)


def _epoch_us(instant: datetime) -> int:
    delta = instant.astimezone(UTC) - _EPOCH
    return (delta.days * 86_400 + delta.seconds) * 1_000_000 + delta.microseconds


@dataclass(frozen=True)
class RelayTime:
    """How long output ``output`` (named ``name`` on the camera) of one camera is on
    within a stretch, as the plans switch it: ``on_s`` seconds in all, ``longest_s``
    the longest time on at once, over ``times`` times on (the runs that overlap merged
    into one time on; a time on that began before the stretch or ends after it counts
    the part within it)."""

    camera: str
    output: int
    name: str
    on_s: float
    longest_s: float
    times: int


def relay_times(
    bundle: Bundle,
    schedules: Iterable[FrameSchedule],
    start: datetime,
    end: datetime,
    *,
    cameras: Sequence[str] | None = None,
) -> list[RelayTime]:
    """Per camera (in the site's order) and output (by number), the times on in
    ``[start, end)`` of every output the plans switch."""
    wanted = set(cameras) if cameras is not None else None
    start_ms, end_ms = _epoch_ms(start), _epoch_ms(end)
    spells: dict[tuple[str, int], list[tuple[int, int]]] = {}
    for plan in schedules:
        switch = {
            i: (c.aux, isinstance(c, AuxOn))
            for i, c in enumerate(plan.command_table)
            if isinstance(c, AuxOn | AuxOff)
        }
        if not switch:
            continue  # the usual walk of presets: no output to look for row by row
        base, plan_end = _epoch_ms(plan.start), _epoch_ms(plan.end)
        for owner, rows in zip(plan.camera_names, plan.rows, strict=True):
            which = rows.which
            since: dict[int, int] = {}
            for i in compress(range(len(which)), map(switch.__contains__, which)):
                number, on = switch[which[i]]
                if on:
                    since.setdefault(number, base + rows.times[i])
                elif number in since:
                    spells.setdefault((owner, number), []).append(
                        (since.pop(number), base + rows.times[i])
                    )
            for number, began in since.items():  # an ON the plan never turns off
                spells.setdefault((owner, number), []).append((began, plan_end))
    site = bundle.site
    order = {name: i for i, name in enumerate(site.cameras)}
    out: list[RelayTime] = []
    for (camera, number), found in sorted(
        spells.items(), key=lambda item: (order.get(item[0][0], len(order)), item[0])
    ):
        if wanted is not None and camera not in wanted:
            continue
        merged = _clipped(_merged(found), start_ms, end_ms)
        if not merged:
            continue
        lengths = [(b - a) / 1000 for a, b in merged]
        known = site.cameras.get(camera)
        name = (known.aux_name(number) if known else None) or f"aux {number}"
        out.append(RelayTime(camera, number, name, sum(lengths), max(lengths), len(merged)))
    return out


def _merged(spells: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """``[on, off)`` spells joined where they overlap or touch (an output switched on
    by two runs at once is on once)."""
    out: list[tuple[int, int]] = []
    for a, b in sorted(spells):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _clipped(spells: list[tuple[int, int]], lo: int, hi: int) -> list[tuple[int, int]]:
    return [(max(a, lo), min(b, hi)) for a, b in spells if a < hi and b > lo]


@dataclass(frozen=True)
class BusLoad:
    """Frames one bus must carry over a stretch, against what its line can carry.

    ``peak_frames`` is the most frames in any ``LOAD_WINDOW_S`` window, which starts at
    ``peak_at``; ``peak_sources`` are the routines with frames in it, most first.
    """

    bus: str
    frames: int
    seconds: float
    capacity_fps: float
    peak_frames: int
    peak_at: datetime | None
    peak_sources: tuple[str, ...]

    @property
    def mean_fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    @property
    def peak_fps(self) -> float:
        return self.peak_frames / LOAD_WINDOW_S

    @property
    def window_capacity(self) -> int:
        """Frames the line carries in one load window (120 in a second at 9600 8N1)."""
        return int(self.capacity_fps * LOAD_WINDOW_S + 1e-9)

    @property
    def over(self) -> bool:
        return self.peak_frames > self.window_capacity


def bus_loads(
    bundle: Bundle, schedules: Iterable[FrameSchedule], start: datetime, end: datetime
) -> list[BusLoad]:
    """Per bus (in the site's order), the frames due in ``[start, end)`` and the exact
    busiest second, with the routines that fill it."""
    site = bundle.site
    start_ms, end_ms = _epoch_ms(start), _epoch_ms(end)
    seconds = (end_ms - start_ms) / 1000
    window = round(LOAD_WINDOW_S * 1000)
    per_bus = _due_rows(bundle, schedules, start_ms, end_ms)
    out: list[BusLoad] = []
    for name, parts in per_bus.items():
        capacity = site.buses[name].capacity_fps
        frames = sum(len(rows) + len(stops) * (STOP_COPIES - 1) for _, _, rows, stops in parts)
        out.append(_exact(name, parts, window, frames=frames, seconds=seconds, capacity=capacity))
    return out


# What one camera of one plan puts on its bus: the plan's start (epoch ms), its name,
# the times (ms from its start) of the commands due in the range, and those of them that
# are stops (sent STOP_COPIES times).
_Part = tuple[int, str, Sequence[int], Sequence[int]]


def _due_rows(
    bundle: Bundle, schedules: Iterable[FrameSchedule], start_ms: int, end_ms: int
) -> dict[str, list[_Part]]:
    bus_of = {name: camera.bus for name, camera in bundle.site.cameras.items()}
    per_bus: dict[str, list[_Part]] = {name: [] for name in bundle.site.buses}
    for plan in schedules:
        base = _epoch_ms(plan.start)
        stops = {i for i, c in enumerate(plan.command_table) if isinstance(c, Stop)}
        lo, hi = start_ms - base, end_ms - base
        for camera, rows in enumerate(plan.rows):
            bus = bus_of.get(plan.camera_names[camera])
            parts = per_bus.get(bus) if bus is not None else None
            if parts is None or not rows.times:
                continue
            # A camera's commands are in time order: the range is a bisection.
            first, last = bisect_left(rows.times, lo), bisect_left(rows.times, hi)
            due = rows.times[first:last]
            # A plan without a Stop (the usual walk of presets) has none to look for.
            stopping: Sequence[int] = ()
            if stops:
                which = rows.which[first:last]
                stopping = list(compress(due, map(stops.__contains__, which)))
            parts.append((base, plan.source, due, stopping))
    return per_bus


def _exact(
    name: str, parts: list[_Part], window: int, *, frames: int, seconds: float, capacity: float
) -> BusLoad:
    # One int per frame, its ms from the earliest plan's start (fewer digits than epoch
    # ms: they add and sort faster), made by C-level maps; the sources of the busiest
    # window are counted afterwards, by bisection in each camera's times. Tagging every
    # frame with its source instead took 0.11 s of a 96-camera day's 0.3 s (cProfile).
    origin = min((base for base, *_ in parts), default=0)
    items: list[int] = []
    for base, _, times, stops in parts:
        offset = base - origin
        for part in (times, *repeat(stops, STOP_COPIES - 1)):
            items.extend(map(add, part, repeat(offset)) if offset else part)
    items.sort()
    peak, peak_first = busiest(items, window)
    if not items:
        return BusLoad(name, frames, seconds, capacity, 0, None, ())
    at = items[peak_first]
    counts: dict[str, int] = {}
    for base, source, times, stops in parts:
        lo = at + origin - base
        for part in (times, *repeat(stops, STOP_COPIES - 1)):
            found = bisect_left(part, lo + window) - bisect_left(part, lo)
            if found:
                counts[source] = counts.get(source, 0) + found
    order = {source: i for i, source in enumerate(dict.fromkeys(p[1] for p in parts))}
    ranked = tuple(sorted(counts, key=lambda source: (-counts[source], order[source])))
    peak_at = datetime.fromtimestamp((origin + at) / 1000, UTC)
    return BusLoad(name, frames, seconds, capacity, peak, peak_at, ranked)


def busiest(items: list[int], window: int, shift: int = 0) -> tuple[int, int]:
    """``(count, first index)`` of the fullest ``window`` ms in sorted events, each
    ``time_ms << shift | tag`` (plain ms with no shift): the window that opens with the
    earliest event of the most.

    Events are counted per whole window first; a window lies within two whole ones,
    so only where two neighbours hold at least the best found so far is counted
    exactly, busiest first. A day's 465,000 frames: 0.05 s, where a bisection from
    every event took 0.2 s (cProfile). With more events than whole windows, the
    windows' edges are found by bisection instead of each event's window counted:
    the bench day's frames, 0.056 s against 0.087 s (timeit).
    """
    if not items:
        return 0, 0
    # Plain ms are their own times: copying a day's 465,000 of them took 0.05 s.
    times = [event >> shift for event in items] if shift else items
    lowest, highest = times[0] // window, times[-1] // window
    wholes: Sequence[int]
    if highest - lowest < len(times):
        wholes = range(lowest, highest + 1)
        edges = range(lowest * window, (highest + 2) * window, window)
        marks = list(map(bisect_left, repeat(times), edges))
        counts = list(map(sub, marks[1:], marks))
        pairs = list(map(add, counts, [*counts[1:], 0]))
    else:
        per = Counter(map(floordiv, times, repeat(window)))  # in time order: sorted input
        wholes = list(per)
        following = map(per.get, map((1).__add__, per), repeat(0))
        pairs = list(map(add, per.values(), following))
    # The fullest pair first sets a high bar; then, in time order, only pairs that
    # reach it are counted (the earliest of equal windows wins).
    top = wholes[pairs.index(max(pairs))]
    best, first = _fullest_from(times, window, top, 0, 0)
    for at in compress(range(len(pairs)), map(ge, pairs, repeat(best))):
        if pairs[at] >= best:
            best, first = _fullest_from(times, window, wholes[at], best, first)
    return best, first


def _fullest_from(
    times: list[int], window: int, whole: int, best: int, first: int
) -> tuple[int, int]:
    """:func:`busiest`'s ``(count, first index)`` so far, with the windows that open in
    whole window ``whole`` counted."""
    lo = bisect_left(times, whole * window)
    hi = bisect_left(times, (whole + 1) * window, lo)
    for index in range(lo, hi):
        count = bisect_left(times, times[index] + window, index) - index
        if count > best or (count == best and index < first):
            best, first = count, index
    return best, first


_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


def _at_ms(epoch_ms: int) -> datetime:
    return _EPOCH + timedelta(milliseconds=epoch_ms)


def _epoch_ms(instant: datetime) -> int:
    delta = instant.astimezone(UTC) - _EPOCH
    return (delta.days * 86_400 + delta.seconds) * 1000 + delta.microseconds // 1000
