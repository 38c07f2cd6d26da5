"""Plays one camera's part of a compiled occurrence onto its bus; pauses and resumes it.

A :class:`Runner` holds the commands of one (routine, occurrence, camera) and the
monotonic instant ``base`` at which the occurrence started. It does not own a thread:
the engine calls :meth:`Runner.feed` whenever :meth:`Runner.next_feed` comes round,
and the runner hands every command due within the look-ahead to the bus with
``not_before = base + offset`` (the arbiter paces it to the wire from there). Feeding
a little ahead, rather than the whole night at once, keeps the arbiter's queue short
and lets a pause cancel everything not yet sent.

Scheduled frames carry a ``latest`` deadline (``stale_s`` after their time) so that a
port that comes back after an outage does not get a burst of stale go-tos; stops and
relay OFFs have none, because late is better than never for them.

Pause (the camera was taken by a higher owner) cancels the runner's queued frames and
stops what its own schedule had running: a Stop if a movement, patrol or autopan was
in progress, an OFF for every relay it had switched on. Resume asks the compiler's
resume function where the occurrence stands now and continues at the *next* step,
never replaying what was missed; a relay hold (lights dusk to dawn) is the exception:
its one step is switched on again for the rest of its window.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from scheduler.bus.lanes import Lane
from scheduler.engine.recorder import RunHandle
from scheduler.engine.safety import FrameSink
from scheduler.errors import QueueFullError
from scheduler.protocol import AuxOff, AuxOn, Command, Stop
from scheduler.tour.calendar import Occurrence
from scheduler.tour.compiler import END_STEP, FrameSchedule, StepSpan, TimedCommand
from scheduler.tour.model import RelayJob, Routine, Tour

log = logging.getLogger(__name__)

#: how long a runner waits before it tries a full arbiter queue again
QUEUE_FULL_RETRY_S = 0.05

#: a relay or movement whose scheduled end lies within this of "now" counts as running
#: at a pause (its OFF or Stop may be in flight, or queued and just cancelled)
_RECENT_S = 1.0


class RunnerState(enum.Enum):
    WAITING = "waiting"  # its first command is not due yet
    PLAYING = "playing"  # it owns the camera and feeds the bus
    PAUSED = "paused"  # a higher owner has the camera
    DONE = "done"


@dataclass(frozen=True, slots=True)
class Interval:
    """Something the schedule keeps running from ``start_s`` to ``end_s``."""

    start_s: float
    end_s: float
    aux: int | None  # None: a movement (ended by a Stop)


def intervals(commands: Sequence[TimedCommand]) -> list[Interval]:
    """Relay ON..OFF and movement..Stop spans of a camera's commands."""
    out: list[Interval] = []
    relay_on: dict[int, float] = {}
    moving_since: float | None = None
    for tc in commands:
        cmd = tc.command
        if isinstance(cmd, AuxOn):
            relay_on.setdefault(int(cmd.aux), tc.offset_s)
        elif isinstance(cmd, AuxOff):
            start = relay_on.pop(int(cmd.aux), None)
            if start is not None:
                out.append(Interval(start, tc.offset_s, int(cmd.aux)))
        elif isinstance(cmd, Stop):
            if moving_since is not None:
                out.append(Interval(moving_since, tc.offset_s, None))
                moving_since = None
        elif cmd.latches_motion and moving_since is None:
            moving_since = tc.offset_s
    end = float("inf")
    out.extend(Interval(start, end, aux) for aux, start in relay_on.items())
    if moving_since is not None:
        out.append(Interval(moving_since, end, None))
    return out


def rank_of(routine: Routine) -> str:
    """``tour``, ``maintenance`` or ``relay``: how the routine holds its camera."""
    if isinstance(routine, Tour):
        return "tour"
    return "relay" if isinstance(routine, RelayJob) else "maintenance"


@dataclass(frozen=True, slots=True)
class CameraPlan:
    """One camera's part of a compiled occurrence: its commands and its step spans."""

    camera: str
    address: int
    commands: tuple[TimedCommand, ...]
    spans: tuple[StepSpan, ...]


def split_by_camera(plan: FrameSchedule) -> dict[str, CameraPlan]:
    """Every camera's part of ``plan``, in one pass (not one pass per camera)."""
    commands: dict[str, list[TimedCommand]] = {}
    spans: dict[str, list[StepSpan]] = {}
    for tc in plan.commands:
        commands.setdefault(tc.camera, []).append(tc)
    for span in plan.spans:
        spans.setdefault(span.camera, []).append(span)
    out = {}
    for camera in plan.cameras():
        own = spans.get(camera, [])
        cmds = commands.get(camera, [])
        address = own[0].address if own else (cmds[0].address if cmds else 0)
        out[camera] = CameraPlan(camera, address, tuple(cmds), tuple(own))
    return out


@dataclass(frozen=True, slots=True)
class Resumed:
    """Where a camera's plan stands at an offset: the step running, the next, the rest."""

    running: StepSpan | None
    next: StepSpan | None
    commands: tuple[TimedCommand, ...]
    spans: tuple[StepSpan, ...]


def resume_in(part: CameraPlan, offset_s: float) -> Resumed:
    """The step after ``offset_s`` (seconds from the occurrence start) and what follows.

    The same answer as :func:`scheduler.tour.resume.resume` (the tests check it), worked
    out on the plan the runner already holds instead of compiling the occurrence again
    for every camera that is handed back.
    """
    offset = round(offset_s * 1000) / 1000  # the compiler's millisecond grid
    running = next((s for s in part.spans if s.contains(offset)), None)
    upcoming = tuple(
        s
        for s in part.spans
        if s.start_s > offset or (s.start_s == offset and (running is None or s is running))
    )
    if not upcoming:
        return Resumed(running, None, (), ())
    keep = {(s.round, s.step) for s in upcoming}
    commands = tuple(c for c in part.commands if (c.tag.round, c.tag.step) in keep)
    return Resumed(running, upcoming[0], commands, upcoming)


class Runner:
    """One camera's part of one occurrence, played onto the bus from ``base``."""

    def __init__(
        self,
        ident: int,
        routine: Routine,
        occurrence: Occurrence,
        plan: FrameSchedule,
        part: CameraPlan,
        *,
        bus: str,
        base: float,
        revision: int | None = None,
    ) -> None:
        self.id = ident
        self.routine = routine
        self.occurrence = occurrence
        self.camera = part.camera
        self.address = part.address
        self.bus = bus
        self.base = base
        self.revision = revision
        self.seed = plan.seed
        self.duration_s = plan.duration_s
        self.full = part
        self.prefix = f"r{ident}:"
        self.state = RunnerState.WAITING
        self.run: RunHandle | None = None
        self._pending: list[TimedCommand] = list(part.commands)
        self._next = 0
        self._spans: tuple[StepSpan, ...] = part.spans
        self._fed_until = float("-inf")  # offset of the last command handed over
        self._intervals = intervals(part.commands)
        self.resumed = 0
        self.agenda_seq = 0  # the engine's agenda entry that is current for this runner
        self.blocked_until = float("-inf")  # the arbiter's queue was full: not before

    # identity ----------------------------------------------------------------------

    @property
    def kind(self) -> str:
        return rank_of(self.routine)

    @property
    def holder(self) -> str:
        """The ownership key of this runner (one per routine, occurrence and camera)."""
        return f"{self.kind}:{self.routine.name}@{self.occurrence.start.isoformat()}"

    @property
    def priority(self) -> int:
        return int(self.routine.priority)

    def __repr__(self) -> str:
        return f"<Runner {self.id} {self.routine.name} {self.camera} {self.state.value}>"

    # time --------------------------------------------------------------------------

    def due(self, tc: TimedCommand) -> float:
        return self.base + tc.offset_s

    @property
    def first_due(self) -> float | None:
        return self.due(self.full.commands[0]) if self.full.commands else None

    @property
    def last_due(self) -> float:
        return self.due(self.full.commands[-1]) if self.full.commands else self.base

    def offset(self, now: float) -> float:
        return now - self.base

    def next_feed(self, lookahead: float) -> float | None:
        """When :meth:`feed` next has something to hand over (None: nothing left)."""
        if self.state is not RunnerState.PLAYING or self._next >= len(self._pending):
            return None
        return self.due(self._pending[self._next]) - lookahead

    @property
    def done(self) -> bool:
        return self.state is RunnerState.DONE

    def next_action(self, lookahead: float) -> float | None:
        """When the engine must next look at this runner (monotonic), None: never."""
        if self.state is RunnerState.WAITING:
            first = self.first_due
            return self.base if first is None else first - lookahead
        if self.state is RunnerState.PLAYING:
            feed = self.next_feed(lookahead)
            return max(feed, self.blocked_until) if feed is not None else self.last_due
        if self.state is RunnerState.PAUSED:
            return self.end_at
        return None

    def finished(self, now: float) -> bool:
        """Everything handed over and the last command's time has come."""
        if self._next < len(self._pending):
            return False
        return now >= self.last_due or not self._pending

    def span_at(self, now: float) -> StepSpan | None:
        """The step running at monotonic ``now`` (None between steps or outside)."""
        offset = self.offset(now)
        return next((s for s in self._spans if s.contains(offset)), None)

    def next_span(self, now: float) -> StepSpan | None:
        offset = self.offset(now)
        return next((s for s in self._spans if s.start_s > offset), None)

    # playing -----------------------------------------------------------------------

    def feed(self, sink: FrameSink, now: float, *, lookahead: float, stale: float) -> int:
        """Hand every command due by ``now + lookahead`` to ``sink``; how many went."""
        count = 0
        while self._next < len(self._pending):
            tc = self._pending[self._next]
            not_before = self.due(tc)
            if not_before > now + lookahead:
                break
            must_go = isinstance(tc.command, Stop | AuxOff)
            latest = None if must_go else max(not_before, now) + stale
            try:
                sink.submit(
                    tc.address,
                    tc.command,
                    lane=tc.lane,
                    not_before=not_before,
                    latest=latest,
                    tag=self.tag_of(tc),
                    block=False,
                )
            except QueueFullError:
                # Back-pressure: try again a little later rather than at once, in a loop.
                self.blocked_until = now + QUEUE_FULL_RETRY_S
                break
            self._fed_until = tc.offset_s
            self._next += 1
            count += 1
        return count

    def skip_one(self) -> None:
        """Give up the command due next (its ON could not be journaled)."""
        if self._next < len(self._pending):
            self._next += 1

    def tag_of(self, tc: TimedCommand) -> str:
        step = "end" if tc.tag.step == END_STEP else str(tc.tag.step + 1)
        return f"{self.prefix}{self.routine.name}#{step}"

    # pause and resume ----------------------------------------------------------------

    def pause(self, sink: FrameSink, cancel: Callable[[str], int], now: float) -> list[Command]:
        """Cancel what is queued and stop what this runner's schedule has running."""
        cancelled = cancel(self.prefix)
        offset = self.offset(now)
        cleanup: list[Command] = []
        fed_until = self._fed_until
        for interval in self._intervals:
            # Started (handed to the bus) and not over long enough ago to be sure.
            if interval.start_s > fed_until or interval.end_s < offset - _RECENT_S:
                continue
            command: Command = Stop() if interval.aux is None else AuxOff(interval.aux)
            if command not in cleanup:
                cleanup.append(command)
        for command in cleanup:
            sink.submit(self.address, command, lane=Lane.SAFETY, tag=f"{self.prefix}pause")
        self._pending, self._next = self._pending[self._next :], 0
        self.state = RunnerState.PAUSED
        log.debug("%r paused: %d queued frame(s) cancelled, cleanup %s", self, cancelled, cleanup)
        return cleanup

    @property
    def end_at(self) -> float:
        """When this runner's part is over (monotonic), run or not: a window's close,
        or a job's last command on this camera (not the last camera's)."""
        if self.occurrence.end is None:
            return self.last_due
        return max(self.last_due, self.base + self.duration_s)

    def resume(self, now: float) -> StepSpan | None:
        """Continue at the next step after ``now``; the step it will start with (or None)."""
        self.resumed += 1
        if isinstance(self.routine, RelayJob):
            return self._resume_relay(now)
        point = resume_in(self.full, now - self.base)
        offset = self.offset(now)
        self._pending = [c for c in point.commands if c.offset_s >= offset - 1e-9]
        self._spans = point.spans
        self._intervals = intervals(self._pending)
        self._fed_until = float("-inf")
        self._next = 0
        self.state = RunnerState.PLAYING
        return point.next

    def _resume_relay(self, now: float) -> StepSpan | None:
        # A relay hold has one step for the whole window: put its ON back now and keep
        # its OFF at the close, instead of leaving the output off until tomorrow.
        offset = self.offset(now)
        commands = list(self.full.commands)
        off = [c for c in commands if isinstance(c.command, AuxOff) and c.offset_s > offset]
        if not off:
            self._pending, self._next, self.state = [], 0, RunnerState.PLAYING
            return None
        on = [c._replace(offset_s=offset) for c in commands if isinstance(c.command, AuxOn)]
        self._pending = [*on, *off]
        self._intervals = intervals(self._pending)
        self._fed_until = float("-inf")
        self._next = 0
        self.state = RunnerState.PLAYING
        return self.full.spans[0] if self.full.spans else None

    def start(self) -> None:
        """Begin playing from the first command (an occurrence caught at its start)."""
        self.state = RunnerState.PLAYING

    def finish(self) -> None:
        self.state = RunnerState.DONE
        self._pending, self._next = [], 0
