"""A step that chooses its frame ahead of the soonest start, and writes on the instant.

The core is driven with plain instants; the arbiter on a fake clock whose waits jump
(``autojump``), so that its wait for the chosen frame's instant takes no real time.
"""

from __future__ import annotations

import itertools
from datetime import UTC, datetime

import pytest

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.core import BusCore, Send, Wait
from scheduler.bus.lanes import Lane
from scheduler.bus.pacing import LineFormat
from scheduler.protocol import Command, GotoPreset, Stop, ZoomLensSpeed
from scheduler.testing import FakeClock

from .conftest import FakeLine

FT = 80 / 9600
TOL = 0.01 * FT
WALL = datetime(2026, 1, 1, tzinfo=UTC)
WINDOW = 0.0005
_names = itertools.count()


def queue(core: BusCore, address: int, command: Command, at: float, lane: Lane) -> None:
    item = core.make_item(
        address,
        command,
        lane=lane,
        not_before=at,
        latest=None,
        tag=None,
        clock=FakeClock(),
        coalesce=False,
    )
    core.enqueue(item, at, WALL)


def sent(core: BusCore, now: float, window: float = 0.0) -> Send:
    """The frame chosen at ``now``, written as the arbiter does: at once, or at its
    instant when that is still to come."""
    action = core.next_action(now, WALL, window)
    assert isinstance(action, Send)
    begins = max(now, action.at)
    core.commit(action, begins, begins, WALL)
    return action


@pytest.fixture
def core() -> BusCore:
    made = BusCore(LineFormat())
    for i in range(10):
        queue(made, 1 + i, ZoomLensSpeed(i % 4), 0.0, Lane.SCHEDULED)
    return made


def test_without_a_window_a_frame_goes_at_the_step_itself(core: BusCore) -> None:
    first = sent(core, 1.0)
    assert first.at <= 1.0, "it could have gone already: it goes at once"
    early = core.next_action(1.0 + FT - 2 * TOL, WALL)
    assert isinstance(early, Wait)
    assert early.target == pytest.approx(1.0 + FT)


@pytest.mark.parametrize(
    ("before", "decided", "why"),
    [
        (WINDOW / 2, True, "inside the window: chosen now, written at its instant"),
        (WINDOW, True, "the window's edge"),
        (WINDOW * 1.5, False, "beyond: wait for a later step"),
    ],
)
def test_a_frame_that_may_start_within_the_window_is_chosen_ahead(
    core: BusCore, before: float, decided: bool, why: str
) -> None:
    sent(core, 1.0)
    soonest = 1.0 + FT - TOL  # the tolerance before the next slot
    action = core.next_action(soonest - before, WALL, WINDOW)
    if decided:
        assert isinstance(action, Send), why
        assert action.at == pytest.approx(soonest), "never before it may start"
        assert action.target == pytest.approx(1.0 + FT), "its slot"
        assert action.planned == pytest.approx(1.0 + FT), "booked at its slot"
    else:
        assert isinstance(action, Wait), why
        assert action.target == pytest.approx(1.0 + FT)


def test_a_step_that_comes_late_writes_at_once(core: BusCore) -> None:
    sent(core, 1.0)
    action = core.next_action(1.0 + FT + 0.001, WALL, WINDOW)
    assert isinstance(action, Send)
    assert action.at == pytest.approx(1.0 + FT - TOL), "past: written at once"
    assert action.target == pytest.approx(1.0 + FT)
    assert action.planned == pytest.approx(1.0 + FT), "1 ms late is carried"


def test_frames_chosen_ahead_keep_the_spacing_floor_and_the_schedule() -> None:
    # Steps run anywhere from the window before the frame's slot to after it: the
    # writes never come closer than (1 - slack) slots, and lateness (0.3 ms in seven
    # frames, less than the 6 x 83 us the floor makes up meanwhile) is made up.
    core = BusCore(LineFormat(), capacity=512)
    for i in range(400):
        queue(core, 1 + i % 96, ZoomLensSpeed(i % 4), 0.0, Lane.SCHEDULED)
    offsets = itertools.cycle([-WINDOW, -WINDOW / 3, 0.0, 0.0003, -TOL, 0.00002, 0.0])
    starts: list[float] = []
    now = 1.0
    while len(core.queue):
        action = core.next_action(now, WALL, WINDOW)
        if isinstance(action, Wait):
            assert action.target is not None
            now = action.target + next(offsets)
            continue
        begins = max(now, action.at)
        starts.append(begins)
        core.commit(action, begins, begins, WALL)
    gaps = [b - a for a, b in itertools.pairwise(starts)]
    assert min(gaps) >= (1 - 0.01) * FT - 1e-9
    # 400 frames in 399 slots and the lateness of the last step, no more.
    assert starts[-1] - starts[0] <= 399 * FT + 0.0003 + 1e-9


def test_waiting_for_a_deadline_is_no_frame_start() -> None:
    # A frame due at 2.0 whose deadline, 1.5, comes first: the step at the deadline
    # drops it, and nothing may be chosen ahead for the deadline itself.
    core = BusCore(LineFormat())
    item = core.make_item(
        3,
        GotoPreset(1),
        lane=Lane.SCHEDULED,
        not_before=2.0,
        latest=2.0,
        tag=None,
        clock=FakeClock(),
    )
    core.enqueue(item, 1.0, WALL)
    queue(core, 4, GotoPreset(2), 5.0, Lane.SCHEDULED)
    action = core.next_action(1.0, WALL, WINDOW)
    assert action == Wait(pytest.approx(2.0 + 2e-9), pytest.approx(2.0))


@pytest.mark.parametrize(
    ("chosen", "arriving", "preempted", "why"),
    [
        (Lane.SCHEDULED, Lane.SAFETY, True, "a stop does not wait behind a chosen frame"),
        (Lane.SCHEDULED, Lane.MANUAL, True, "nor does an operator"),
        (Lane.SCHEDULED, Lane.SCHEDULED, False, "the same lane waits its turn"),
        (Lane.SCHEDULED, Lane.BACKGROUND, False, "a less urgent one waits"),
        (Lane.SAFETY, Lane.SAFETY, False, "nothing is more urgent than safety"),
    ],
)
def test_a_more_urgent_frame_queued_meanwhile_preempts_the_chosen_one(
    chosen: Lane, arriving: Lane, preempted: bool, why: str
) -> None:
    core = BusCore(LineFormat())
    queue(core, 1, GotoPreset(1), 0.0, chosen)
    action = core.next_action(1.0, WALL, WINDOW)
    assert isinstance(action, Send)
    assert not core.preempted(action)
    queue(core, 2, Stop(), 1.0, arriving)
    assert core.preempted(action) is preempted, why


def test_the_wait_after_a_frame_is_what_deciding_again_would_say(core: BusCore) -> None:
    for now in (1.0, 1.0 + FT + 0.003, 1.0 + 3 * FT):
        sent(core, now)
        assert core.next_wait() == core.next_action(now + 1e-6, WALL)


# The arbiter ---------------------------------------------------------------------------


class HookClock(FakeClock):
    """A fake clock whose waits jump, running ``hook`` first (once)."""

    def __init__(self) -> None:
        super().__init__(autojump=True)
        self.hook: object = None
        self.slept: list[float] = []

    def sleep(self, seconds: float) -> None:
        hook, self.hook = self.hook, None
        if callable(hook):
            hook()
        self.slept.append(seconds)
        super().sleep(seconds)


@pytest.fixture
def hook_clock() -> HookClock:
    return HookClock()


@pytest.fixture
def bus(hook_clock: HookClock) -> BusArbiter:
    line = FakeLine(hook_clock)
    made = BusArbiter(line, clock=hook_clock, name=f"fake://ahead-{next(_names)}")
    made.open()
    made.line = line  # type: ignore[attr-defined]
    return made


def test_the_arbiter_writes_a_frame_chosen_ahead_on_its_instant(
    bus: BusArbiter, hook_clock: HookClock
) -> None:
    for i in range(3):
        bus.submit(1 + i, GotoPreset(1), coalesce=False)
    first = bus.pump(WINDOW)
    assert first is not None
    soonest = hook_clock.monotonic() + FT - TOL
    hook_clock.advance_to(soonest - WINDOW / 2)
    bus.pump(WINDOW)
    assert hook_clock.slept == [pytest.approx(WINDOW / 2)], "waited for its instant"
    line: FakeLine = bus.line  # type: ignore[attr-defined]
    assert line.starts()[-1] == pytest.approx(soonest)
    bus.close(drain=False)


def test_a_stop_submitted_while_a_frame_waits_for_its_instant_goes_first(
    bus: BusArbiter, hook_clock: HookClock
) -> None:
    for i in range(3):
        bus.submit(1 + i, GotoPreset(1), coalesce=False)
    bus.pump(WINDOW)
    hook_clock.advance_to(hook_clock.monotonic() + FT - TOL - WINDOW / 2)
    hook_clock.hook = lambda: bus.submit(9, Stop(), lane=Lane.SAFETY)
    bus.pump(WINDOW)
    line: FakeLine = bus.line  # type: ignore[attr-defined]
    assert [address for address, _ in line.commands()] == [1, 9], "the stop took the slot"
    assert bus.stats().queued == 3  # the go-to it displaced, the rest, the stop's copy
    bus.close(drain=False)
