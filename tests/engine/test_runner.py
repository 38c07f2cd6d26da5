"""The runner: feeding ahead, pausing (cancel + stop what its schedule had running),
resuming at the next step exactly as the compiler's resume function says."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scheduler.bus.lanes import Lane
from scheduler.engine.runner import (
    Interval,
    Runner,
    RunnerState,
    intervals,
    resume_in,
    split_by_camera,
)
from scheduler.errors import QueueFullError
from scheduler.protocol import AuxOff, AuxOn, Command, Stop
from scheduler.tour.calendar import Occurrence
from scheduler.tour.compiler import compile_occurrence
from scheduler.tour.loader import load_texts
from scheduler.tour.model import Bundle
from scheduler.tour.resume import resume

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
    part = split_by_camera(plan)[camera]
    return Runner(1, tour, OCC, plan, part, bus="main", base=base)


def test_split_by_camera_matches_the_compilers_own_split(bundle: Bundle) -> None:
    plan = compile_occurrence(bundle.site, bundle.tours["t"], OCC)
    for camera, part in split_by_camera(plan).items():
        own = plan.for_camera(camera)
        assert part.commands == own.commands
        assert part.spans == own.spans


@settings(max_examples=100, deadline=None)
@given(st.floats(min_value=-5, max_value=3700))
def test_resume_in_agrees_with_the_compilers_resume(bundle: Bundle, offset: float) -> None:
    # Hypothesis calls this with one fixture value; that is what we want here.
    tour = bundle.tours["t"]
    plan = compile_occurrence(bundle.site, tour, OCC)
    parts = split_by_camera(plan)
    instant = START + timedelta(milliseconds=round(offset * 1000))
    for camera, part in parts.items():
        theirs = resume(bundle.site, tour, OCC, instant, camera=camera, seed=plan.seed)
        ours = resume_in(part, offset)
        assert ours.next == theirs.next
        assert ours.running == theirs.running
        assert ours.commands == theirs.remainder.commands


@pytest.mark.parametrize(
    ("commands", "expected", "reason"),
    [
        ([(0, AuxOn(3)), (5, AuxOff(3))], [Interval(0, 5, 3)], "a relay ON..OFF"),
        ([(0, Stop())], [], "a stop alone starts nothing"),
        ([(1, AuxOn(1))], [Interval(1, float("inf"), 1)], "an ON never switched off"),
        ([(0, AuxOn(1)), (1, AuxOn(1)), (2, AuxOff(1))], [Interval(0, 2, 1)], "ON twice"),
    ],
)
def test_intervals(
    bundle: Bundle,
    commands: list[tuple[float, Command]],
    expected: list[Interval],
    reason: str,
) -> None:
    template = runner_of(bundle).full.commands[0]
    tcs = [template._replace(offset_s=t, command=c) for t, c in commands]
    assert intervals(tcs) == expected, reason


def test_feed_hands_over_only_the_lookahead(bundle: Bundle) -> None:
    runner = runner_of(bundle)
    runner.start()
    sink = Sink()
    assert runner.feed(sink, 1000.0, lookahead=0.5, stale=2.0) == 1  # goto 2 at 0
    assert runner.feed(sink, 1000.0, lookahead=0.5, stale=2.0) == 0
    address, _, lane, not_before, latest, tag = sink.frames[0]
    assert (address, lane, not_before, latest) == (1, Lane.SCHEDULED, 1000.0, 1002.0)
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
    return next(c.offset_s for c in runner.full.commands if isinstance(c.command, AuxOn))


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
    goto = next(s for s in runner.full.spans if s.verb == "goto" and s.start_s > 0)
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
    later = 1000.0 + 100.0
    step = runner.resume(later)
    assert step is not None and step.start_s >= 100.0
    runner.feed(sink, later, lookahead=0.5, stale=2.0)
    runner.feed(sink, later + step.start_s - 100.0, lookahead=0.5, stale=2.0)
    assert sink.frames, "the next step went out"
    assert all(nb is None or nb >= later - 1e-6 for _, _, _, nb, _, _ in sink.frames)
    assert sink.frames[0][3] == pytest.approx(1000.0 + step.start_s)
