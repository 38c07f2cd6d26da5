"""Plays one camera's part of a compiled occurrence onto its bus; pauses and resumes it.

A :class:`Runner` holds the :class:`~scheduler.tour.track.Track` of one (routine,
occurrence, camera): the camera's compact rows of the plan, no command objects, and
the monotonic instant ``base`` at which the occurrence started. It does not own a
thread: the engine calls :meth:`Runner.feed` whenever :meth:`Runner.next_feed` comes
round, and the runner hands every row due within the look-ahead to the bus with
``not_before = base + offset`` (the arbiter paces it to the wire from there). Feeding a
little ahead, rather than the whole night at once, keeps the arbiter's queue short and
lets a pause cancel everything not yet sent. What a runner keeps is an index into its
track, so its cost per frame does not depend on how long the window is.

Scheduled frames carry a ``latest`` deadline, ``stale_s`` after their due time, so
that a port that comes back after an outage, or a feed that fell behind, does not get
a burst of stale go-tos; stops and relay OFFs have none, because late is better than
never for them.

Pause (the camera was taken by a higher owner) cancels the runner's queued frames and
stops what its own schedule had running: a Stop if a movement, patrol or autopan was
in progress, an OFF for every relay it had switched on (the runner keeps that state
as it feeds). Resume asks :func:`scheduler.tour.track.position` where the occurrence
stands now and continues at the *next* step, never replaying what was missed; a relay
hold (lights dusk to dawn) is the exception: its one step is switched on again for the
rest of its window.
"""

from __future__ import annotations

import enum
import logging
from bisect import bisect_left
from collections import deque
from collections.abc import Callable, Sequence

from scheduler.bus.lanes import Lane
from scheduler.engine.recorder import RunHandle
from scheduler.engine.safety import FrameSink
from scheduler.errors import QueueFullError
from scheduler.protocol import AuxOff, AuxOn, Command, Stop
from scheduler.tour.calendar import Occurrence
from scheduler.tour.compiler import END_STEP, Event, StepSpan
from scheduler.tour.model import RelayJob, Routine, Tour
from scheduler.tour.track import Kind, Track, position

log = logging.getLogger(__name__)

#: how long a runner waits before it tries a full arbiter queue again
QUEUE_FULL_RETRY_S = 0.05

#: a relay whose scheduled end lies within this of "now" counts as on at a pause (its
#: OFF may be in flight, or queued and just cancelled; a second OFF is harmless)
_RECENT_S = 1.0
_RECENT_MS = round(_RECENT_S * 1000)
#: steps that switch an output: run only straight after the step that positions the head
RELAY_VERBS = frozenset({"wash", "wiper", "lights", "aux"})
#: the receiver's own movements, sent again on resume for what is left of their step
_NATIVE_VERBS = frozenset({"patrol", "autopan"})
#: a native step with less than this left is not sent again
_REISSUE_MIN_MS = 1_000
#: a latch due this close to a pause may be in flight: the pause stops it all the same
_IN_FLIGHT_MS = 100
#: rows and spans of a streamed track over by more than this are forgotten (ms)
_KEEP_MS = 5_000
#: how often a paused runner moves its streamed track on (a chunk is 10 minutes)
KEEP_UP_S = 300.0


def _never() -> bool:
    return False


class RunnerState(enum.Enum):
    WAITING = "waiting"  # its first command is not due yet
    PLAYING = "playing"  # it owns the camera and feeds the bus
    PAUSED = "paused"  # a higher owner has the camera
    DONE = "done"


def rank_of(routine: Routine) -> str:
    """``tour``, ``maintenance`` or ``relay``: how the routine holds its camera."""
    if isinstance(routine, Tour):
        return "tour"
    return "relay" if isinstance(routine, RelayJob) else "maintenance"


def holder_of(routine: Routine, occurrence: Occurrence) -> str:
    """The ownership key of a routine's runners of one occurrence (one per camera)."""
    return f"{rank_of(routine)}:{routine.name}@{occurrence.start.isoformat()}"


class _Running:
    """What the rows handed to the bus so far keep running: relays switched ON and
    not yet OFF, a movement not yet stopped, and the recent closes (offsets in ms).

    Kept as the rows are fed, so a pause knows what to undo without a scan."""

    __slots__ = ("closes", "moving", "relays")

    def __init__(self) -> None:
        self.relays: dict[int, int] = {}
        self.moving: int | None = None
        self.closes: deque[tuple[int, int | None]] = deque()

    def fed(self, kind: int, command: Command, offset: int) -> None:
        if isinstance(command, AuxOn):
            self.relays.setdefault(int(command.aux), offset)
        elif isinstance(command, AuxOff):
            if self.relays.pop(int(command.aux), None) is not None:
                self._closed(offset, int(command.aux))
        elif kind == Kind.STOP:
            if self.moving is not None:
                self.moving = None
                self._closed(offset, None)
        elif kind == Kind.LATCH and self.moving is None:
            self.moving = offset

    def _closed(self, offset: int, aux: int | None) -> None:
        closes = self.closes
        closes.append((offset, aux))
        while closes and closes[0][0] < offset - 10 * _RECENT_MS:
            closes.popleft()  # a bounded memory: only the last few seconds matter

    def cleanup(self, offset_ms: int, moving: bool | None = None) -> list[Command]:
        """Stops and OFFs for what is running, or ended within ``_RECENT_S``.

        ``moving`` is what the wire says of the head (frames actually sent): then only a
        movement in progress gets a stop. A stop sent to a head that is not moving is
        not harmless: it cuts the preset slew the next owner starts at once.
        """
        out: list[Command] = []
        recent = [aux for end, aux in self.closes if end >= offset_ms - _RECENT_MS]
        for aux in [*self.relays, *recent]:
            if aux is None:
                continue
            command = AuxOff(aux)
            if command not in out:
                out.append(command)
        latch = self.moving
        if moving is None:
            moving = latch is not None or any(aux is None for aux in recent)
        elif latch is not None and -_IN_FLIGHT_MS <= latch - offset_ms <= _IN_FLIGHT_MS:
            moving = True  # its latch may be on the wire this instant, not yet seen sent
        if moving:
            out.insert(0, Stop())
        return out


class Runner:
    """One camera's part of one occurrence, played onto the bus from ``base``."""

    def __init__(
        self,
        ident: int,
        routine: Routine,
        occurrence: Occurrence,
        track: Track,
        *,
        bus: str,
        base: float,
        revision: int | None = None,
    ) -> None:
        plan = track.plan
        self.id = ident
        self.routine = routine
        self.occurrence = occurrence
        self.track = track
        self.camera = track.camera
        self.address = track.address
        self.bus = bus
        self.base = base
        self.revision = revision
        self.seed = plan.seed
        self.duration_s = plan.duration_s
        self.prefix = f"r{ident}:"
        self.state = RunnerState.WAITING
        self.run: RunHandle | None = None
        # What is left to play: ``_rows[_next:]`` (the track's rows, or a short list
        # of its own for a relay hold put back on), and spans from ``_span_from``.
        self._rows: Sequence[Event] = track.events
        self._next = 0
        self._span_from = 0
        #: rows before this index are sent now if their time has passed (a re-issue)
        self._catch_up = 0
        self._running = _Running()
        self._cut = False  # a broken stream's running steps were stopped
        self._kept_up_at = base  # when a paused streamed track was last moved on
        self.resumed = 0
        #: whether the end position may be left out (the engine sets it for jobs whose
        #: end is "return": true while a lower owner waits to take the camera back)
        self.hand_back: Callable[[], bool] = _never
        self.agenda_seq = 0  # the engine's agenda entry that is current for this runner
        self.blocked_until = float("-inf")  # the arbiter's queue was full: not before
        first = track.first_time
        self.first_due: float | None = None if first is None else base + first / 1000

    # identity ----------------------------------------------------------------------

    @property
    def kind(self) -> str:
        return rank_of(self.routine)

    @property
    def holder(self) -> str:
        """The ownership key of this runner (one per routine, occurrence and camera)."""
        return holder_of(self.routine, self.occurrence)

    @property
    def priority(self) -> int:
        return int(self.routine.priority)

    def __repr__(self) -> str:
        return f"<Runner {self.id} {self.routine.name} {self.camera} {self.state.value}>"

    # time --------------------------------------------------------------------------

    def offset(self, now: float) -> float:
        return now - self.base

    @property
    def last_due(self) -> float:
        """When the last row is due; until a streamed track is exhausted, its close."""
        track = self.track
        if track.exhausted:
            return self.base if track.last_time is None else self.base + track.last_time / 1000
        return self.base + self.duration_s

    def next_feed(self, lookahead: float) -> float | None:
        """When :meth:`feed` next has something to hand over (None: nothing left)."""
        if self.state is not RunnerState.PLAYING:
            return None
        if self._next >= len(self._rows) and not self._refill(None):
            return None
        return self.base + self._rows[self._next][0] / 1000 - lookahead

    def keep_up(self, now: float) -> None:
        """Move a paused runner's streamed track on to ``now``, forgetting what is over
        (a resume after a long hold then builds one chunk, not the hours missed)."""
        self._kept_up_at = now
        if self.state is not RunnerState.PAUSED or self._rows is not self.track.events:
            return
        rows, spans = self.track.cover(round(self.offset(now) * 1000) - _KEEP_MS)
        self._next = max(0, self._next - rows)
        self._catch_up = max(0, self._catch_up - rows)
        self._span_from = max(0, self._span_from - spans)

    def _refill(self, now: float | None) -> bool:
        """Load the next chunk of a streamed track once every held row is handed over;
        with ``now``, first forget what has been over for a while (a resume only ever
        looks ahead of now, so nothing it needs goes)."""
        track = self.track
        if self._rows is not track.events or track.exhausted:
            return False
        if now is not None:
            over = round(self.offset(now) * 1000) - _KEEP_MS
            rows = min(self._next, bisect_left(track.times, over))
            spans = 0
            while spans < len(track.spans) and track.spans[spans][1] < over:
                spans += 1
            track.drop(rows, spans)
            self._next -= rows
            self._catch_up = max(0, self._catch_up - rows)
            self._span_from = max(0, self._span_from - spans)
        return track.more()

    @property
    def done(self) -> bool:
        return self.state is RunnerState.DONE

    @property
    def pending_more(self) -> bool:
        """Whether a streamed track has rows still to come."""
        return not self.track.exhausted

    def next_action(self, lookahead: float) -> float | None:
        """When the engine must next look at this runner (monotonic), None: never."""
        if self.state is RunnerState.WAITING:
            first = self.first_due
            return self.base if first is None else first - lookahead
        if self.state is RunnerState.PLAYING:
            feed = self.next_feed(lookahead)
            return max(feed, self.blocked_until) if feed is not None else self.last_due
        if self.state is RunnerState.PAUSED:
            if self.track.exhausted:
                return self.end_at
            # A streamed track keeps up while paused, so the resume has little to do.
            return min(self.end_at, self._kept_up_at + KEEP_UP_S)
        return None

    def finished(self, now: float) -> bool:
        """Everything handed over and the last command's time has come."""
        if self._next < len(self._rows) or (self._rows is self.track.events and self.pending_more):
            return False
        return now >= self.last_due or not self._rows

    def span_at(self, now: float) -> StepSpan | None:
        """The step running at monotonic ``now`` (None between steps or outside)."""
        index = self.track.span_index_at(round(self.offset(now) * 1000))
        if index is None or index < self._span_from:
            return None
        return self.track.span(index)

    def next_span(self, now: float) -> StepSpan | None:
        index = max(self._span_from, self.track.span_index_after(round(self.offset(now) * 1000)))
        return self.track.span(index) if index < len(self.track.spans) else None

    # playing -----------------------------------------------------------------------

    def feed(self, sink: FrameSink, now: float, *, lookahead: float, stale: float) -> int:
        """Hand every row due by ``now + lookahead`` to ``sink``; how many went."""
        count = 0
        rows, track, base = self._rows, self.track, self.base
        table, kinds = track.plan.command_table, track.kinds
        horizon = now + lookahead
        while self._next < len(rows) or self._refill(now):
            row = rows[self._next]
            offset = row[0]
            # The very sum next_feed() makes, so a runner woken for a row feeds it.
            not_before = base + offset / 1000
            if not_before > horizon:
                break
            if self._next < self._catch_up and not_before < now:
                not_before = now
            if row[3] == END_STEP and self.hand_back():
                # A job ending in "return" with a lower owner waiting: no go-to home
                # for the tour to undo a moment later; the tour's own step comes next.
                self._next += 1
                continue
            which = row[2]
            kind = kinds[which]
            command = table[which]
            must_go = kind in (Kind.STOP, Kind.OFF)
            try:
                sink.submit(
                    self.address,
                    command,
                    lane=Lane.SAFETY if must_go else Lane.SCHEDULED,
                    not_before=not_before,
                    # Counted from when it was due, not from when it was fed: a row fed
                    # late (a full queue, a slow engine) is dropped, not sent stale.
                    latest=None if must_go else not_before + stale,
                    tag=self.tag_of(row),
                    block=False,
                )
            except QueueFullError:
                # Back-pressure: try again a little later rather than at once, in a loop.
                self.blocked_until = now + QUEUE_FULL_RETRY_S
                break
            if kind != Kind.OTHER:
                self._running.fed(kind, command, offset)
            self._next += 1
            count += 1
        if track.broken is not None and not self._cut:
            self._cut_short(sink, now)
        return count

    def _cut_short(self, sink: FrameSink, now: float) -> None:
        # A plan that could not be streamed to its end: what it has running is stopped
        # now rather than left to the watchdog (a relay) or never (a movement).
        self._cut = True
        cleanup = self._running.cleanup(round(self.offset(now) * 1000))
        for command in cleanup:
            sink.submit(self.address, command, lane=Lane.SAFETY, tag=f"{self.prefix}cut")
        log.error(
            "%s on %s ends early: %s; stopped what it had running (%s)",
            self.routine.name,
            self.camera,
            self.track.broken,
            ", ".join(map(str, cleanup)) or "nothing",
        )

    def skip_one(self) -> None:
        """Give up the row due next (its ON could not be journaled)."""
        if self._next < len(self._rows):
            self._next += 1

    def tag_of(self, row: Event) -> str:
        step = row[3]
        return f"{self.prefix}{self.routine.name}#{'end' if step == END_STEP else step + 1}"

    # pause and resume ----------------------------------------------------------------

    def pause(
        self,
        sink: FrameSink,
        cancel: Callable[[str], int],
        now: float,
        *,
        moving: Callable[[], bool] | None = None,
    ) -> list[Command]:
        """Cancel what is queued and stop what this runner's schedule has running.

        ``moving()`` (asked after the cancel) says whether the head is moving by the
        frames that reached the wire; without it, what this runner fed decides."""
        cancelled = cancel(self.prefix)
        offset = round(self.offset(now) * 1000)
        cleanup = self._running.cleanup(offset, None if moving is None else moving())
        for command in cleanup:
            sink.submit(self.address, command, lane=Lane.SAFETY, tag=f"{self.prefix}pause")
        self._running = _Running()
        self.state = RunnerState.PAUSED
        self._kept_up_at = now
        log.debug("%r paused: %d queued frame(s) cancelled, cleanup %s", self, cancelled, cleanup)
        return cleanup

    @property
    def end_at(self) -> float:
        """When this runner's part is over (monotonic), run or not: a window's close,
        or a job's last command on this camera (not the last camera's)."""
        if self.occurrence.end is None:
            return self.last_due
        return max(self.last_due, self.base + self.duration_s)

    def resume(self, now: float, *, grace_s: float = 0.0) -> StepSpan | None:
        """Continue at the next step after ``now``; the step it will start with (or None).

        Never a relay step out of order: a tour that would resume at a relay step
        (a wash, say, whose go-to it missed) skips to the step after it; a job that
        would resume inside a round starts the round again from its first step when
        that round began no more than ``grace_s`` ago, else goes to its end position.
        A patrol or autopan that was running is sent again for what is left of it.
        """
        self.resumed += 1
        self._running = _Running()
        self.state = RunnerState.PLAYING
        if isinstance(self.routine, RelayJob):
            return self._resume_relay(now)
        track = self.track
        offset = round(self.offset(now) * 1000)
        at = position(track, offset / 1000)
        self._rows = track.events
        nxt = at.next
        if nxt is not None and self.kind == "maintenance":
            nxt = self._job_resume_at(nxt, offset, round(grace_s * 1000))
        elif nxt is not None:
            while nxt < len(track.spans) and track.spans[nxt][3] != END_STEP:
                if self.track.plan.verbs[track.spans[nxt][3]] not in RELAY_VERBS:
                    break
                nxt += 1
        if nxt is None or nxt >= len(track.spans):
            self._next, self._span_from = len(track.events), len(track.spans)
            return None
        self._next, self._span_from = track.first_event_of(nxt), nxt
        running = at.running
        if (
            running is not None
            and nxt == at.next  # going on as planned: no round restarted, no step skipped
            and track.spans[running][3] != END_STEP
            and track.plan.verbs[track.spans[running][3]] in _NATIVE_VERBS
            and track.spans[running][1] - offset >= _REISSUE_MIN_MS
        ):
            # The receiver's own patrol or autopan: start it again now for the rest of
            # its step (its stop stays at the step's end), rather than idle until then.
            self._next = track.first_event_of(running)
            self._span_from = running
            self._catch_up = self._next + 1
        return track.span(self._span_from)

    def _job_resume_at(self, nxt: int, offset: int, grace_ms: int) -> int | None:
        """Where a maintenance job picks up: ``nxt`` at a round's start or its end; inside
        a round, that round's first step (``base`` moved so it starts now) within the
        grace, else the end position (None: the job has none)."""
        track = self.track
        spans = track.spans
        step, rnd = spans[nxt][3], spans[nxt][4]
        if step in (0, END_STEP):
            return nxt
        first = nxt
        while first > 0 and spans[first - 1][4] == rnd and spans[first - 1][3] != END_STEP:
            first -= 1
        began = spans[first][0]
        if spans[first][3] == 0 and offset - began <= grace_ms:
            log.info(
                "%s on %s: round %d started %.0f s ago: starting it again from its first step",
                self.routine.name,
                self.camera,
                rnd + 1,
                (offset - began) / 1000,
            )
            self.base += (offset - began) / 1000
            return first
        end = next((i for i in range(nxt, len(spans)) if spans[i][3] == END_STEP), None)
        log.info(
            "%s on %s: not resumed in the middle of round %d (it began %.0f s ago, past the "
            "grace of %.0f s): %s",
            self.routine.name,
            self.camera,
            rnd + 1,
            (offset - began) / 1000,
            grace_ms / 1000,
            "going to its end position" if end is not None else "it ends here",
        )
        return end

    def _resume_relay(self, now: float) -> StepSpan | None:
        # A relay hold has one step for the whole window: put its ON back now and keep
        # its OFF at the close, instead of leaving the output off until tomorrow.
        track = self.track
        offset = round(self.offset(now) * 1000)
        off = [r for r in track.events if track.kind(r) == Kind.OFF and r[0] > offset]
        if not off:
            self._rows, self._next = (), 0
            return None
        on = [(offset, *r[1:]) for r in track.events if track.kind(r) == Kind.ON]
        self._rows = [*on, *off]
        self._next = 0
        return track.span(0) if track.spans else None

    def start(self) -> None:
        """Begin playing from the first command (an occurrence caught at its start)."""
        self.state = RunnerState.PLAYING

    def finish(self) -> None:
        self.state = RunnerState.DONE
        self._rows, self._next = (), 0
