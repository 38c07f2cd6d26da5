"""PURE: one camera's part of a compiled plan, and where it stands at an offset.

A :class:`Track` is a camera's rows of a :class:`~scheduler.tour.compiler.FrameSchedule`
(its ``events`` and ``span_rows``, tuples of ints) with their offsets beside them, so
that "where does this camera's plan stand at offset t" is a bisection rather than a
scan of the night. Nothing here builds a command object per row: a row becomes a
:class:`~scheduler.tour.compiler.TimedCommand` only when something asks for that row
(the runner, when it hands the row to the bus).

:func:`position` is the one resume algorithm: the engine's runners use it when a
camera is handed back or a restart joins a window, and :mod:`scheduler.tour.resume`
answers with it. Its rules: the step *running* at the offset is the one whose span
contains it; the plan continues at the *next* step (the running one only if it starts
exactly at the offset), never replaying the rest of the running step; a step without
commands (a wait) may be the next step.

Within one camera the compiler keeps rows in time order, no two at one instant, and
a step's rows after the rows of the steps before it (the last Stop or OFF of a step
may be pushed by the address spacing past a following wait's start, never past the
next command); the tests check these against a linear scan.
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

from scheduler.bus.lanes import Lane
from scheduler.protocol import AuxOff, AuxOn, Command, Stop
from scheduler.tour.compiler import (
    END_STEP,
    Event,
    FrameSchedule,
    SpanRow,
    StepSpan,
    Tag,
    TimedCommand,
)
from scheduler.tour.stream import Chunk, PlanStream, StreamTooDense

__all__ = ["Kind", "Position", "Track", "kinds_of", "position", "split", "stream_tracks"]


class Kind:
    """What a command does to the state a pause must undo (ints, for speed)."""

    OTHER = 0
    LATCH = 1  # starts a movement, patrol or autopan: ended by a Stop
    STOP = 2
    ON = 3
    OFF = 4


def kinds_of(table: Sequence[Command]) -> tuple[int, ...]:
    """The :class:`Kind` of each command of a plan's command table."""
    out = []
    for command in table:
        if isinstance(command, Stop):
            out.append(Kind.STOP)
        elif isinstance(command, AuxOn):
            out.append(Kind.ON)
        elif isinstance(command, AuxOff):
            out.append(Kind.OFF)
        elif command.latches_motion:
            out.append(Kind.LATCH)
        else:
            out.append(Kind.OTHER)
    return tuple(out)


@dataclass(eq=False)
class Track:
    """One camera's rows of ``plan``: ``events`` and ``spans`` in time order, with
    ``times`` (ms) and ``span_starts`` (ms) for bisection.

    A whole track has every row. A streamed one (``source``, from
    :func:`stream_tracks`) holds a few chunks: :meth:`more` appends the next,
    :meth:`drop` forgets rows that are over, :meth:`cover` moves the buffer forward
    to an offset; so what it holds does not grow with the window's length.
    """

    plan: FrameSchedule
    camera: str
    index: int
    address: int
    events: list[Event]
    spans: list[SpanRow]
    kinds: tuple[int, ...]
    source: Iterator[Chunk] | None = None
    times: list[int] = field(init=False)
    span_starts: list[int] = field(init=False)
    #: the offset of the last row seen so far (of the whole track once exhausted)
    last_time: int | None = field(default=None, init=False)
    #: the offset of the track's very first row (kept when it is dropped)
    first_time: int | None = field(default=None, init=False)
    #: why a streamed track ended before its plan did (None: it did not)
    broken: str | None = field(default=None, init=False)
    _span_of: dict[tuple[int, int], int] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.times = [e[0] for e in self.events]
        self.span_starts = [s[0] for s in self.spans]
        if self.events:
            self.first_time, self.last_time = self.events[0][0], self.events[-1][0]

    # a buffer over a stream -----------------------------------------------------------

    @property
    def exhausted(self) -> bool:
        """Every row of the plan has been appended (a whole track always)."""
        return self.source is None

    def more(self) -> bool:
        """Append the next chunk with rows in it (and the spans of any chunk before it
        that had none: a stretch of waits); False when there is none."""
        if self.source is None:
            return False
        try:
            return self._next_chunk(self.source)
        except StreamTooDense as err:
            # The rest of the plan cannot be given without moving rows handed out
            # already: the track ends here, and says why (the runner makes it safe).
            self.source, self.broken = None, str(err)
            return False

    def _next_chunk(self, source: Iterator[Chunk]) -> bool:
        for events, spans in source:
            if spans:
                self.spans.extend(spans)
                self.span_starts.extend(s[0] for s in spans)
                self._span_of = None
            if not events:
                continue
            self.events.extend(events)
            self.times.extend(e[0] for e in events)
            if self.first_time is None:
                self.first_time = events[0][0]
            self.last_time = events[-1][0]
            self._span_of = None
            return True
        self.source = None
        return False

    def drop(self, events: int, spans: int) -> None:
        """Forget the first ``events`` rows and ``spans`` spans (they are over)."""
        if events:
            del self.events[:events], self.times[:events]
        if spans:
            del self.spans[:spans], self.span_starts[:spans]
            self._span_of = None

    def cover(self, offset_ms: int) -> tuple[int, int]:
        """Hold the span running at ``offset_ms`` and the one after it (if the plan has
        them), forgetting rows and spans over before it on the way; how many rows and
        spans were forgotten."""
        dropped_events = dropped_spans = 0
        while self.source is not None and (not self.spans or self.spans[-1][0] <= offset_ms):
            over_events = bisect_left(self.times, offset_ms)
            over_spans = 0
            while over_spans < len(self.spans) and self.spans[over_spans][1] <= offset_ms:
                over_spans += 1
            self.drop(over_events, over_spans)
            dropped_events += over_events
            dropped_spans += over_spans
            if not self.more():
                break
        return dropped_events, dropped_spans

    # rows as values ---------------------------------------------------------------

    def command(self, row: Event) -> Command:
        return self.plan.command_table[row[2]]

    def kind(self, row: Event) -> int:
        return self.kinds[row[2]]

    def lane(self, row: Event) -> Lane:
        kind = self.kinds[row[2]]
        return Lane.SAFETY if kind in (Kind.STOP, Kind.OFF) else Lane.SCHEDULED

    def label(self, step: int) -> str:
        plan = self.plan
        return plan.end_labels[self.index] if step == END_STEP else plan.labels[step]

    def timed(self, row: Event) -> TimedCommand:
        """The row as the compiler's :class:`TimedCommand` (built on demand)."""
        offset, _, which, step, rnd = row
        tag = Tag(self.plan.source, step, self.label(step), rnd)
        command = self.plan.command_table[which]
        return TimedCommand(offset / 1000, self.address, command, self.lane(row), tag, self.camera)

    def span(self, index: int) -> StepSpan:
        start, end, _, step, rnd = self.spans[index]
        verb = "end" if step == END_STEP else self.plan.verbs[step]
        return StepSpan(
            self.camera, self.address, step, rnd, verb, self.label(step), start / 1000, end / 1000
        )

    # where an offset falls ----------------------------------------------------------

    def span_index_at(self, offset_ms: int) -> int | None:
        """The span containing ``offset_ms`` (start <= offset < end), if any."""
        spans = self.spans
        index = bisect_right(self.span_starts, offset_ms) - 1
        # Spans do not overlap; a zero-length one (the end position) may share a start
        # with, or sit just after, the span that contains the offset.
        for candidate in (index, index - 1):
            if candidate >= 0 and spans[candidate][0] <= offset_ms < spans[candidate][1]:
                return candidate
        return None

    def span_index_after(self, offset_ms: int) -> int:
        """The first span starting after ``offset_ms`` (``len(spans)`` if none)."""
        return bisect_right(self.span_starts, offset_ms)

    def first_event_of(self, span_index: int) -> int:
        """The first row of ``spans[span_index]`` or a later step (``len(events)``: none)."""
        if span_index >= len(self.spans):
            return len(self.events)
        index = bisect_left(self.times, self.spans[span_index][0])
        events, spans = self.events, self.spans
        if index < len(events):
            first = events[index]
            if (first[4], first[3]) == (spans[span_index][4], spans[span_index][3]):
                return index  # the usual case: the step's own first command
        # A step's last Stop / OFF, pushed by the address spacing, may lie past the
        # start of a following wait: it is not part of what comes next.
        span_of = self._spans_by_key()
        while index < len(events) and span_of.get((events[index][4], events[index][3]), -1) < (
            span_index
        ):
            index += 1
        return index

    def _spans_by_key(self) -> dict[tuple[int, int], int]:
        # Built on the first resume only (handing a camera back is rare; feeding is not).
        if self._span_of is None:
            self._span_of = {(s[4], s[3]): i for i, s in enumerate(self.spans)}
        return self._span_of


def stream_tracks(stream: PlanStream) -> dict[str, Track]:
    """Every camera's streamed :class:`Track`, its first chunk loaded; cameras whose
    plan has no row are left out."""
    header = stream.plan
    kinds = kinds_of(header.command_table)
    out: dict[str, Track] = {}
    for name, chunks in stream.cameras.items():
        i = header.camera_names.index(name)
        track = Track(header, name, i, header.addresses[i], [], [], kinds, chunks)
        track.more()  # past any stretch of waits to the first row (a tour of waits: its end)
        if track.events:
            out[name] = track
    return out


def split(plan: FrameSchedule) -> dict[str, Track]:
    """Every camera's :class:`Track` of ``plan``, in the routine's camera order; cameras
    the plan gives no step are left out."""
    kinds = kinds_of(plan.command_table)
    return {
        name: Track(
            plan, name, i, plan.addresses[i], list(rows.events(i)), list(rows.span_rows(i)), kinds
        )
        for i, (name, rows) in enumerate(zip(plan.camera_names, plan.rows, strict=True))
        if rows.span_starts
    }


@dataclass(frozen=True, slots=True)
class Position:
    """Where a track stands at an offset (see the module docstring).

    ``running`` and ``next`` are span indexes (None: none); ``event`` is the index of
    the first row to play from ``next`` on (``len(track.events)``: nothing left).
    """

    running: int | None
    next: int | None
    event: int


def position(track: Track, offset_s: float) -> Position:
    """Where ``track`` stands ``offset_s`` seconds after the occurrence start."""
    offset = round(offset_s * 1000)  # the compiler's millisecond grid
    track.cover(offset)
    running = track.span_index_at(offset)
    if running is not None and track.spans[running][0] == offset:
        upcoming = running
    elif running is None:
        upcoming = bisect_left(track.span_starts, offset)
    else:
        upcoming = track.span_index_after(offset)
    if upcoming >= len(track.spans):
        return Position(running, None, len(track.events))
    return Position(running, upcoming, track.first_event_of(upcoming))
