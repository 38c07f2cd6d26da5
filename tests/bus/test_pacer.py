"""The shared pacer: many lines stepped by one thread, each still its own single writer.

On a fake clock the pacer has no thread: the test calls ``run_due()`` and moves the
clock to the time it returns, as the pacer's thread would.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import pytest

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.pacer import SharedPacer
from scheduler.clock import SystemClock
from scheduler.errors import BusError
from scheduler.protocol import GotoPreset, Stop, ZoomLensSpeed
from scheduler.testing import FakeClock

from .conftest import FakeLine

FT = 80 / 9600
_names = itertools.count()


def gaps(starts: list[float]) -> list[float]:
    return [b - a for a, b in itertools.pairwise(starts)]


def run(pacer: SharedPacer, clock: FakeClock, until: float) -> int:
    """Step the pacer until ``until``; how many times it woke."""
    wakes = 0
    while True:
        soonest = pacer.run_due()
        wakes += 1
        if soonest is None or soonest > until:
            clock.advance_to(until)
            return wakes
        clock.advance_to(soonest)


@pytest.fixture
def pacer(clock: FakeClock) -> SharedPacer:
    return SharedPacer(clock, threaded=False)


@pytest.fixture
def lines(clock: FakeClock) -> list[FakeLine]:
    return [FakeLine(clock) for _ in range(3)]


@pytest.fixture
def buses(
    lines: list[FakeLine], clock: FakeClock, pacer: SharedPacer
) -> Iterator[list[BusArbiter]]:
    made = [
        BusArbiter(line, clock=clock, name=f"fake://paced-{next(_names)}", pacer=pacer).start()
        for line in lines
    ]
    yield made
    for bus in made:
        bus.close(drain=False)


def test_one_pacer_paces_every_line_on_its_own_schedule(
    buses: list[BusArbiter], lines: list[FakeLine], pacer: SharedPacer, clock: FakeClock
) -> None:
    assert all(bus.shared and bus.running for bus in buses)
    assert len(pacer) == 3
    t0 = clock.monotonic()
    for bus in buses:
        for i in range(30):
            bus.submit(1 + i, ZoomLensSpeed(i % 4), coalesce=False)
    wakes = run(pacer, clock, t0 + 1.0)
    for line in lines:
        assert len(line.writes) == 30
        assert gaps(line.starts()) == pytest.approx([FT] * 29, abs=1e-9)
    # Lines in phase share a wake-up: the cost grows with frames per line, not lines.
    assert wakes <= 32


def test_a_line_started_later_keeps_its_own_phase(
    buses: list[BusArbiter], lines: list[FakeLine], pacer: SharedPacer, clock: FakeClock
) -> None:
    t0 = clock.monotonic()
    for i in range(10):
        buses[0].submit(1 + i, GotoPreset(1), coalesce=False)
    buses[1].submit(5, GotoPreset(2), not_before=t0 + 0.3 * FT)
    run(pacer, clock, t0 + 1.0)
    assert gaps(lines[0].starts()) == pytest.approx([FT] * 9, abs=1e-9)
    assert lines[1].starts() == pytest.approx([t0 + 0.3 * FT])
    assert lines[2].writes == []


def test_a_submission_to_an_idle_line_is_stepped_at_the_next_wake_up(
    buses: list[BusArbiter], lines: list[FakeLine], pacer: SharedPacer, clock: FakeClock
) -> None:
    assert run(pacer, clock, clock.monotonic() + 1.0) >= 1
    assert pacer.run_due() is None  # nothing queued anywhere: sleep until kicked
    at = clock.monotonic()
    ticket = buses[2].submit(9, Stop(), lane=Lane.SAFETY)
    assert pacer.run_due() is not None  # the kick stepped line 2 at once
    assert lines[2].starts()[0] == pytest.approx(at)
    run(pacer, clock, at + 1.0)
    assert ticket.sent_at == pytest.approx([at, at + 0.1])  # the stop's second copy too


def test_a_closed_line_leaves_the_pacer_and_the_rest_go_on(
    buses: list[BusArbiter], lines: list[FakeLine], pacer: SharedPacer, clock: FakeClock
) -> None:
    t0 = clock.monotonic()
    for bus in buses:
        for i in range(10):
            bus.submit(1 + i, GotoPreset(1), coalesce=False)
    buses[1].close(drain=False)
    assert len(pacer) == 2
    run(pacer, clock, t0 + 1.0)
    assert [len(line.writes) for line in lines] == [10, 0, 10]


def test_a_line_whose_step_fails_is_paused_not_the_others(
    buses: list[BusArbiter], lines: list[FakeLine], pacer: SharedPacer, clock: FakeClock
) -> None:
    def broken(window: float) -> float | None:
        raise RuntimeError("a bug")

    buses[0].paced_prepare = broken  # type: ignore[method-assign]
    t0 = clock.monotonic()
    for bus in buses:
        for i in range(5):
            bus.submit(1 + i, GotoPreset(1), coalesce=False)
    run(pacer, clock, t0 + 0.5)
    assert [len(line.writes) for line in lines] == [0, 5, 5]


def test_pump_is_refused_on_a_paced_line(buses: list[BusArbiter]) -> None:
    with pytest.raises(BusError, match="runs its own thread"):
        buses[0].pump()


@pytest.mark.parametrize(
    ("name", "shared", "why"),
    [
        ("sim://yard", True, "an in-process simulated line never blocks"),
        ("loop://", True, "pyserial's loop-back"),
        ("socket://10.0.0.20:4001", False, "a device server that stops reading would block"),
        ("rfc2217://10.0.0.20:4001", False, "likewise"),
    ],
)
def test_which_lines_the_shared_pacer_takes(name: str, shared: bool, why: str) -> None:
    fake = FakeClock()
    line = FakeLine(fake)
    bus = BusArbiter(line, clock=SystemClock(), name=name).start()
    try:
        assert bus.shared is shared, why
        assert bus.running
    finally:
        bus.close(drain=False)


def test_a_fake_clock_keeps_its_own_thread_unless_given_a_pacer(
    line: FakeLine, clock: FakeClock
) -> None:
    bus = BusArbiter(line, clock=clock, name="sim://own").start()
    try:
        assert not bus.shared
    finally:
        bus.close(drain=False)


def test_lines_due_together_are_all_written_before_any_is_booked(
    buses: list[BusArbiter], lines: list[FakeLine], pacer: SharedPacer, clock: FakeClock
) -> None:
    # Between two lines' writes there is only the write: each line's choice comes
    # before the first, and its booking (and its listeners) after the last.
    log: list[str] = []
    for index, (bus, line) in enumerate(zip(buses, lines, strict=True)):
        line.on_write = lambda index=index: log.append(f"write {index}")
        bus.add_listener(
            lambda event, index=index: (
                log.append(f"sent {index}") if isinstance(event, SentFrame) else None
            )
        )
    t0 = clock.monotonic()
    for bus in buses:
        for i in range(3):
            bus.submit(1 + i, GotoPreset(1), coalesce=False, not_before=t0 + FT)
    run(pacer, clock, t0 + FT / 2)
    assert log == []
    clock.advance_to(t0 + FT)
    pacer.run_due()
    assert log == ["write 0", "write 1", "write 2", "sent 0", "sent 1", "sent 2"]


def test_a_line_closed_and_opened_again_is_stepped_once_on_its_own_schedule(
    clock: FakeClock, pacer: SharedPacer
) -> None:
    line = FakeLine(clock)
    name = f"fake://again-{next(_names)}"
    first = BusArbiter(line, clock=clock, name=name, pacer=pacer).start()
    first.submit(1, GotoPreset(1), not_before=clock.monotonic() + 0.5)
    first.close(drain=False)
    again = BusArbiter(line, clock=clock, name=name, pacer=pacer).start()
    t0 = clock.monotonic()
    for i in range(5):
        again.submit(1 + i, GotoPreset(2), coalesce=False)
    run(pacer, clock, t0 + 1.0)
    assert gaps(line.starts()) == pytest.approx([FT] * 4, abs=1e-9)
    again.close(drain=False)
