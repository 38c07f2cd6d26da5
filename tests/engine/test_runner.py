"""The runner: feeding ahead, pausing (cancel + stop what its schedule had running),
resuming at the next step; and the track's resume algorithm against a linear scan."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scheduler.bus.lanes import Lane
from scheduler.engine.runner import Runner, RunnerState, _Running
from scheduler.errors import QueueFullError
from scheduler.protocol import AuxOff, AuxOn, Command, GotoPreset, Move, Pan, RunPatrol, Stop
from scheduler.tour.calendar import Occurrence
from scheduler.tour.compiler import StepSpan, TimedCommand, compile_occurrence
from scheduler.tour.loader import load_texts
from scheduler.tour.model import Bundle
from scheduler.tour.resume import resume
from scheduler.tour.stream import Chunk, StreamTooDense, stream_occurrence
from scheduler.tour.track import Track, kinds_of, position, split

SITE = """\
site:
  name: s
  timezone: UTC
  location: {latitude: 51.5, longitude: 0.0}
  defaults: {transit: 2s}
  buses: {main: {port: "sim://runner"}}
  cameras:
    a: {address: 1, home: 1, wash_preset: 20}
    b: {address: 2, home: 1, wash_preset: 20}
"""
TOUR = """\
tours:
  t:
    cameras: [a, b]
    schedule: {window: {from: "10:00", to: "11:00"}}
    stagger: 7s
    jitter: 3s
    random: true
    steps:
      - goto: 2
        dwell: 10s
      - move: left
        for: 4s
      - wash: 5s
      - patrol: 1
        for: 20s
      - wait: 3s
"""
START = datetime(2026, 3, 2, 10, tzinfo=UTC)
OCC = Occurrence(START, START + timedelta(hours=1))


@pytest.fixture(scope="module")
def bundle() -> Bundle:
    return load_texts({"site.yaml": SITE, "tour.yaml": TOUR})


@dataclass
class Sink:
    frames: list[tuple[int, Command, Lane, float | None, float | None, str]] = field(
        default_factory=list
    )
    full_after: int | None = None

    def submit(
        self,
        address: int,
        command: Command,
        *,
        lane: Lane,
        not_before: float | None = None,
        latest: float | None = None,
        tag: str = "",
        block: bool = True,
    ) -> object:
        if self.full_after is not None and len(self.frames) >= self.full_after:
            raise QueueFullError("full")
        self.frames.append((address, command, lane, not_before, latest, tag))
        return None


def runner_of(bundle: Bundle, camera: str = "a", base: float = 1000.0) -> Runner:
    tour = bundle.tours["t"]
    plan = compile_occurrence(bundle.site, tour, OCC)
    return Runner(1, tour, OCC, split(plan)[camera], bus="main", base=base)


def test_split_matches_the_compilers_own_split(bundle: Bundle) -> None:
    plan = compile_occurrence(bundle.site, bundle.tours["t"], OCC)
    tracks = split(plan)
    assert list(tracks) == plan.cameras()
    for camera, track in tracks.items():
        own = plan.for_camera(camera)
        assert tuple(map(track.timed, track.events)) == own.commands
        assert tuple(map(track.span, range(len(track.spans)))) == own.spans


def linear_resume(
    commands: tuple[TimedCommand, ...], spans: tuple[StepSpan, ...], offset_s: float
) -> tuple[StepSpan | None, StepSpan | None, tuple[TimedCommand, ...]]:
    """The resume rule by a plain scan (the oracle): the step running, the next step,
    and the commands of the next step and every later one."""
    offset = round(offset_s * 1000) / 1000
    running = next((s for s in spans if s.contains(offset)), None)
    upcoming = [
        s
        for s in spans
        if s.start_s > offset or (s.start_s == offset and (running is None or s is running))
    ]
    keep = {(s.round, s.step) for s in upcoming}
    rest = tuple(c for c in commands if (c.tag.round, c.tag.step) in keep)
    return running, (upcoming[0] if upcoming else None), rest


@settings(max_examples=100, deadline=None)
@given(st.floats(min_value=-5, max_value=3700))
def test_position_agrees_with_a_linear_scan(bundle: Bundle, offset: float) -> None:
    # Hypothesis calls this with one fixture value; that is what we want here.
    tour = bundle.tours["t"]
    plan = compile_occurrence(bundle.site, tour, OCC)
    instant = START + timedelta(milliseconds=round(offset * 1000))
    for camera, track in split(plan).items():
        own = plan.for_camera(camera)
        running, upcoming, rest = linear_resume(own.commands, own.spans, offset)
        at = position(track, offset)
        assert (None if at.running is None else track.span(at.running)) == running
        assert (None if at.next is None else track.span(at.next)) == upcoming
        assert tuple(map(track.timed, track.events[at.event :])) == rest
        theirs = resume(bundle.site, tour, OCC, instant, camera=camera, seed=plan.seed)
        assert (theirs.running, theirs.next, theirs.remainder.commands) == (running, upcoming, rest)


@pytest.mark.parametrize(
    ("fed", "at_ms", "expected", "reason"),
    [
        ([(0, AuxOn(3)), (5000, AuxOff(3))], 5500, [AuxOff(3)], "an OFF just sent may be queued"),
        ([(0, AuxOn(3)), (5000, AuxOff(3))], 7000, [], "an OFF long sent: nothing to undo"),
        ([(0, Stop())], 100, [], "a stop alone starts nothing"),
        ([(1000, AuxOn(1))], 90_000, [AuxOff(1)], "an ON not yet switched off"),
        ([(0, AuxOn(1)), (1, AuxOn(1)), (2, AuxOff(1))], 3, [AuxOff(1)], "ON twice, one OFF"),
        ([(0, Move(pan=Pan.LEFT))], 60_000, [Stop()], "a movement still latched"),
        ([(0, RunPatrol(1)), (20_000, Stop())], 20_400, [Stop()], "a patrol stopped just now"),
        ([(0, GotoPreset(2))], 100, [], "a go-to leaves nothing running"),
    ],
)
def test_pause_undoes_what_the_fed_rows_left_running(
    fed: list[tuple[int, Command]], at_ms: int, expected: list[Command], reason: str
) -> None:
    running = _Running()
    for offset, command in fed:
        running.fed(kinds_of([command])[0], command, offset)
    assert running.cleanup(at_ms) == expected, reason


def test_feed_hands_over_only_the_lookahead(bundle: Bundle) -> None:
    runner = runner_of(bundle)
    runner.start()
    sink = Sink()
    assert runner.feed(sink, 1000.0, lookahead=0.5, stale=2.0) == 1  # goto 2 at 0
    assert runner.feed(sink, 1000.0, lookahead=0.5, stale=2.0) == 0
    address, _, lane, not_before, latest, tag = sink.frames[0]
    assert (address, lane, not_before, latest) == (1, Lane.SCHEDULED, 1000.0, 1002.0)
    assert tag.startswith("r1:t#")


def test_a_row_fed_late_keeps_the_deadline_of_its_due_time(bundle: Bundle) -> None:
    runner = runner_of(bundle)
    runner.start()
    sink = Sink()
    runner.feed(sink, 1001.5, lookahead=0.5, stale=2.0)  # the goto at 0 fed 1.5 s late
    _, _, _, not_before, latest, tag = sink.frames[0]
    assert (not_before, latest) == (1000.0, 1002.0), "stale 2 s after it was due, not fed"
    assert tag.startswith("r1:t#")
    assert runner.next_feed(0.5) is not None and runner.next_feed(0.5) > 1000.0


def test_stops_and_offs_carry_no_deadline(bundle: Bundle) -> None:
    runner = runner_of(bundle)
    runner.start()
    sink = Sink()
    runner.feed(sink, 1000.0 + 3600, lookahead=0.5, stale=2.0)
    for _, command, lane, _, latest, _ in sink.frames:
        if isinstance(command, Stop | AuxOff):
            assert latest is None and lane is Lane.SAFETY
        else:
            assert latest is not None


def test_a_full_queue_holds_the_command_back(bundle: Bundle) -> None:
    runner = runner_of(bundle)
    runner.start()
    sink = Sink(full_after=0)
    assert runner.feed(sink, 1000.0, lookahead=0.5, stale=2.0) == 0
    assert runner.next_action(0.5) == pytest.approx(1000.05), "retried a little later"
    sink.full_after = None
    assert runner.feed(sink, 1000.0, lookahead=0.5, stale=2.0) == 1


def _relay_step_start(runner: Runner) -> float:
    track = runner.track
    return next(r[0] / 1000 for r in track.events if isinstance(track.command(r), AuxOn))


def test_pause_inside_a_relay_step_cancels_and_switches_off(bundle: Bundle) -> None:
    runner = runner_of(bundle)
    runner.start()
    sink = Sink()
    on = _relay_step_start(runner)
    now = 1000.0 + on + 1.0
    runner.feed(sink, now, lookahead=0.5, stale=2.0)
    cancelled: list[str] = []
    cleanup = runner.pause(sink, lambda prefix: cancelled.append(prefix) or 3, now)
    assert cancelled == ["r1:"]
    assert AuxOff(3) in cleanup
    assert sink.frames[-1][1:3] == (AuxOff(3), Lane.SAFETY)
    assert runner.state is RunnerState.PAUSED


def test_pause_while_dwelling_sends_nothing(bundle: Bundle) -> None:
    runner = runner_of(bundle)
    runner.start()
    sink = Sink()
    spans = map(runner.track.span, range(len(runner.track.spans)))
    goto = next(s for s in spans if s.verb == "goto" and s.start_s > 0)
    now = 1000.0 + (goto.start_s + goto.end_s) / 2  # mid-dwell, the step before long over
    runner.feed(sink, now, lookahead=0.5, stale=2.0)
    assert runner.pause(sink, lambda prefix: 0, now) == []


def test_resume_continues_at_the_next_step_without_replay(bundle: Bundle) -> None:
    runner = runner_of(bundle)
    runner.start()
    sink = Sink()
    runner.feed(sink, 1000.0, lookahead=0.5, stale=2.0)
    runner.pause(sink, lambda prefix: 0, 1000.0 + 1)
    sink.frames.clear()
    spans = map(runner.track.span, range(len(runner.track.spans)))
    goto = next(s for s in spans if s.verb == "goto" and s.start_s > 60)
    at = (goto.start_s + goto.end_s) / 2  # mid-dwell: the go-to is not sent again
    later = 1000.0 + at
    step = runner.resume(later)
    assert step is not None and step.start_s >= at
    runner.feed(sink, later, lookahead=0.5, stale=2.0)
    assert sink.frames == [], "nothing of the step in progress"
    first = next(r[0] / 1000 for r in runner.track.events if r[0] / 1000 >= step.start_s)
    runner.feed(sink, 1000.0 + first, lookahead=0.5, stale=2.0)
    assert sink.frames, "the next step went out"
    assert all(nb is None or nb >= later - 1e-6 for _, _, _, nb, _, _ in sink.frames)
    assert sink.frames[0][3] == pytest.approx(1000.0 + first)


def test_a_stream_that_breaks_stops_what_it_had_running(bundle: Bundle) -> None:
    tour = bundle.tours["t"]
    header = stream_occurrence(bundle.site, tour, OCC).plan
    on = header.command_table.index(AuxOn(3))

    def chunks() -> Iterator[Chunk]:
        yield [(0, 0, on, 2, 0)], [(0, 5000, 0, 2, 0)]  # a wash switched on...
        raise StreamTooDense("t: a's plan is too dense to stream")  # ...and no more

    track = Track(header, "a", 0, 1, [], [], kinds_of(header.command_table), chunks())
    track.more()
    runner = Runner(1, tour, OCC, track, bus="main", base=1000.0)
    runner.start()
    sink = Sink()
    runner.feed(sink, 1000.0, lookahead=0.5, stale=2.0)
    assert track.exhausted and track.broken is not None
    assert [(c, lane) for _, c, lane, *_ in sink.frames] == [
        (AuxOn(3), Lane.SCHEDULED),
        (AuxOff(3), Lane.SAFETY),
    ], "the wash it had switched on is switched off at once"
    runner.feed(sink, 1001.0, lookahead=0.5, stale=2.0)
    assert len(sink.frames) == 2, "once"
