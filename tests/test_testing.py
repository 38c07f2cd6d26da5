"""The fake clock in ``scheduler.testing``: what its docstring promises, held to it."""

from __future__ import annotations

import threading

import pytest

from scheduler.testing import FakeClock


def test_autojump_moves_a_timed_wait_by_its_whole_timeout_at_once() -> None:
    clock = FakeClock(autojump=True)
    t0 = clock.monotonic()
    assert clock.wait(threading.Event(), 2.5) is False
    assert clock.monotonic() - t0 == pytest.approx(2.5)


def test_autojump_does_not_move_a_wait_whose_event_is_already_set() -> None:
    clock = FakeClock(autojump=True)
    t0 = clock.monotonic()
    event = threading.Event()
    event.set()
    assert clock.wait(event, 10.0) is True
    assert clock.monotonic() == t0


def test_autojump_adds_every_wait_and_does_not_look_for_idleness() -> None:
    # Not trio's autojump: each wait jumps whatever else is pending, so two threads
    # sleeping 1 s side by side move the clock 2 s, where on trio's they would move it 1 s.
    clock = FakeClock(autojump=True)
    t0 = clock.monotonic()
    sleepers = [threading.Thread(target=clock.sleep, args=(1.0,)) for _ in range(2)]
    for sleeper in sleepers:
        sleeper.start()
    for sleeper in sleepers:
        sleeper.join(5)
    assert clock.monotonic() - t0 == pytest.approx(2.0)


def test_without_autojump_a_wait_ends_only_when_the_clock_is_advanced() -> None:
    clock = FakeClock()
    event = threading.Event()
    result: list[bool] = []
    waiter = threading.Thread(target=lambda: result.append(clock.wait(event, 5.0)))
    waiter.start()
    waiter.join(0.05)
    assert waiter.is_alive(), "real time passing does not end a fake-clock wait"
    clock.advance(5.0)
    waiter.join(5)
    assert result == [False]
