"""A long window played from a stream: what reaches the wire is the whole plan's, on
time, across chunk boundaries and after a join in the middle, and what a runner holds
stays a few chunks."""

from __future__ import annotations

import threading
from datetime import UTC, datetime, timedelta
from typing import Any

from pytest import MonkeyPatch

from scheduler.engine import runtime
from scheduler.engine.runner import KEEP_UP_S
from scheduler.engine.testing import SITE, Rig
from scheduler.protocol import AuxOff, AuxOn, Command, GotoPreset, Stop
from scheduler.tour.calendar import Occurrence
from scheduler.tour.compiler import compile_occurrence
from scheduler.tour.stream import DEFAULT_HORIZON_S

OPEN = datetime(2026, 3, 2, 22, 0, tzinfo=UTC)
NIGHT = """\
tours:
  night:
    cameras: [gate, quay]
    schedule: {window: {from: "22:00", to: "06:00"}}
    stagger: 3s
    jitter: 2s
    steps:
      - goto: 2
        dwell: 20s
      - move: left
        for: 3s
      - goto: 3
        dwell: 15s
      - wash: 4s
"""
OCC = Occurrence(OPEN, OPEN + timedelta(hours=8))
FRAME = 1 / 120  # one frame at 9600 8N1


def rig(start: datetime) -> Rig:
    files = {"site.yaml": SITE, "night.yaml": NIGHT}
    return Rig(files, start, presets={1: [1, 2, 3, 20], 2: [1, 2, 3, 20]})


def planned(r: Rig, address: int, since: float, until: float) -> list[tuple[float, Command]]:
    """The whole plan's commands to ``address`` due in [since, until) rig seconds."""
    bundle = r.engine.bundle
    plan = compile_occurrence(bundle.site, bundle.tours["night"], OCC)
    offset = (OCC.start - r.wall0).total_seconds()
    due = [(c.offset_s + offset, c.command) for c in plan.commands if c.address == address]
    return [(t, c) for t, c in due if since <= t < until]


def played(r: Rig, address: int, since: float) -> list[tuple[float, Command]]:
    return [(t, c) for t, c in r.commands(address) if t >= since]


def same_on_time(got: list[tuple[float, Command]], want: list[tuple[float, Command]]) -> None:
    assert [c for _, c in got] == [c for _, c in want]
    # Sent at their due time, give or take the frames of the other camera and a stop's copy.
    late = [g - w for (g, _), (w, _) in zip(got, want, strict=True)]
    assert min(late) >= -1e-6 and max(late) <= 4 * FRAME + 0.11


def stopped_copies(commands: list[tuple[float, Command]]) -> list[tuple[float, Command]]:
    """One entry for each stop the line saw twice (a stop is sent twice, 100 ms apart)."""
    out: list[tuple[float, Command]] = []
    for t, c in commands:
        if isinstance(c, Stop) and out and isinstance(out[-1][1], Stop) and t - out[-1][0] < 0.2:
            continue
        out.append((t, c))
    return out


def test_a_night_plays_the_whole_plan_across_chunks() -> None:
    r = rig(OPEN - timedelta(seconds=5))
    r.run(5 + 2.5 * DEFAULT_HORIZON_S)  # past two chunk boundaries
    since, until = 5.0, 5 + 2.4 * DEFAULT_HORIZON_S
    for address in (1, 2):
        got = stopped_copies([x for x in played(r, address, since) if x[0] < until + 1])
        want = planned(r, address, since, until)
        assert len(want) > 150
        same_on_time(got[: len(want)], want)
    held = max(len(runner.track.events) for runner in r.engine.runners())
    assert held <= 4 * 200, "a runner holds a few chunks, not the night"


def test_a_join_in_the_middle_of_the_night_plays_the_rest_of_the_plan() -> None:
    join = OPEN + timedelta(hours=4, minutes=7, seconds=11)
    r = rig(join)
    r.run(120)
    for address in (1, 2):
        # Joined at the next step: before it only the start-up stop, then the whole
        # plan's commands from that step on, on time (never the rest of a step that was
        # running at the join, such as a wash's OFF without its ON).
        got = stopped_copies(played(r, address, 0.0))
        assert got[0][1] == Stop() and got[0][0] < 0.1, "the start-up stop"
        first_step = next(t for t, _ in planned(r, address, 0.0, 118) if t >= got[1][0] - 0.1)
        want = planned(r, address, first_step, 118)
        while want and isinstance(want[0][1], AuxOff):
            want.pop(0)  # the close of a wash skipped at the join: its ON never went
        same_on_time(got[1 : 1 + len(want)], want)
        ons = [c for _, c in got if isinstance(c, AuxOn)]
        offs = [c for _, c in got if isinstance(c, AuxOff)]
        assert len(offs) >= len(ons) - 1, "every ON played has its OFF"
    for runner in r.engine.runners():
        assert not runner.track.exhausted
        assert len(runner.track.events) <= 4 * 200, "moved on to the join, the night not held"


def test_a_stalled_engine_still_has_its_relay_cut_at_the_limit() -> None:
    # The engine's own threads on the rig's fake clock; the test holds the engine's
    # lock, so its thread can do nothing at all while the wash limit (10 s) runs out.
    files = {"site.yaml": SITE}
    r = Rig(files, OPEN, start_engine=False)
    r.engine.start(threads=True)
    try:
        # With threads, a manual command answers once its frame has left: ask from a
        # thread of its own while this one moves the clock on.
        answers: list[dict[str, object]] = []
        asking = threading.Thread(
            target=lambda: answers.append(r.engine.manual("gate", AuxOn(3), None))
        )
        asking.start()
        on_at = _run_until_seen(r, AuxOn(3))
        asking.join(5)
        assert answers and "sent" in str(answers[0]["message"])
        with r.engine._lock:
            r.clock.advance(9.9)
            off_at = _run_until_seen(r, AuxOff(3))
        limit = off_at - on_at
        # (Within half a second: the clock moves on in steps while the threads catch up.)
        assert 10.0 <= limit <= 10.5, f"the OFF {limit:.3f} s after the ON"
    finally:
        _stop(r)


def _run_until_seen(r: Rig, command: Command) -> float:
    """Move the fake clock on in 5 ms steps until the line has taken ``command`` in;
    when it did, by the line's own stamp (rig seconds)."""
    for _ in range(10_000):
        found = next((t.at for t in r.line.received if t.command == command), None)
        if found is not None:
            return found - r.mono0
        r.clock.advance(0.005)
        # Let the threads the clock woke act on it before the next step.
        threading.Event().wait(0.002)
    raise AssertionError(f"{command} never reached the line")


def _stop(r: Rig) -> None:
    """Stop a threaded engine on the fake clock: its shutdown waits on that clock."""
    stopper = threading.Thread(target=r.engine.stop, daemon=True)
    stopper.start()
    while stopper.is_alive():
        r.clock.advance(0.05)
        stopper.join(0.005)


def test_status_and_the_bus_go_on_while_a_reload_compiles(monkeypatch: MonkeyPatch) -> None:
    # The reload's compile (a job missed 30 s ago, to run once) is held up on purpose:
    # meanwhile the engine's lock is free, so status answers and ticks keep feeding
    # the tour already running.
    r = rig(OPEN)
    r.run(30)
    compiling, release = threading.Event(), threading.Event()
    real = runtime._prepare

    def slow_prepare(*args: Any, **kwargs: Any) -> Any:
        compiling.set()
        assert release.wait(10), "the test let the compile go"
        return real(*args, **kwargs)

    monkeypatch.setattr(runtime, "_prepare", slow_prepare)
    r.source.change("extra.yaml", EXTRA)
    reload = threading.Thread(target=r.engine.reload, daemon=True)
    reload.start()
    try:
        assert compiling.wait(10), "the reload reached its compile"
        before = len(r.commands(1))
        status = r.engine.status()  # would wait on the lock if the compile held it
        assert {c["camera"]: c["run"] for c in status["cameras"]}["gate"] == "night"
        r.run(30)
        assert len(r.commands(1)) > before, "the night tour played on meanwhile"
    finally:
        release.set()
        reload.join(10)
    assert not reload.is_alive()
    assert "extra" in r.engine.bundle.jobs


EXTRA = """\
jobs:
  extra:
    cameras: [quay]
    schedule: {at: "22:00"}
    end: stay
    steps: [{goto: 3, dwell: 2s}]
"""


def test_a_paused_runner_keeps_up_and_resumes_on_the_plan() -> None:
    r = rig(OPEN)
    r.run(60)
    r.engine.hold("gate", None)  # a manual hold for two hours of the night
    r.run(2 * 3600)
    runner = next(x for x in r.engine.runners() if x.camera == "gate")
    assert len(runner.track.events) <= 4 * 200, "a few chunks held"
    now_s = runner.offset(r.clock.monotonic())
    # Moved on while paused: it holds the last few chunks, not the rows of the pause.
    assert runner.track.times[0] / 1000 >= now_s - KEEP_UP_S - 3 * DEFAULT_HORIZON_S
    released = r.clock.monotonic() - r.mono0
    r.engine.release("gate")
    r.run(300)
    got = stopped_copies(played(r, 1, released))
    # After the hand-back: the whole plan's next step and everything after it, on time.
    first_step = next(t for t, _ in planned(r, 1, released, released + 290) if t >= got[0][0] - 0.1)
    want = planned(r, 1, first_step, released + 290)
    while want and isinstance(want[0][1], AuxOff):
        want.pop(0)  # the close of a wash skipped at the resume: its ON never went
    same_on_time(got[: len(want)], want)


WAITS = """\
tours:
  idle:
    cameras: [gate]
    schedule: {window: {from: "22:00", to: "02:00"}}
    end: home
    steps: [{wait: 5m}]
"""


def test_a_tour_of_waits_still_sends_the_camera_home_at_the_close() -> None:
    r = Rig({"site.yaml": SITE, "idle.yaml": WAITS}, OPEN - timedelta(seconds=5))
    # Four hours of waits: many chunks with spans and no row before the one with the end.
    r.run(5 + 4 * 3600 + 5)
    homes = [t for t, c in r.commands(1) if c == GotoPreset(1)]
    assert homes and abs(homes[0] - (5 + 4 * 3600)) < 0.1, "home at the window's close"
