"""The Wakeup flag: an Event's calls for one waiter, on one lock kept for good."""

from __future__ import annotations

import threading

from scheduler.clock import SystemClock, Wakeup
from scheduler.testing import FakeClock


def test_a_new_wakeup_is_not_set_and_a_wait_without_time_says_so() -> None:
    wakeup = Wakeup()
    assert not wakeup.is_set()
    assert wakeup.wait(0) is False
    assert wakeup.wait(-1.0) is False
    assert SystemClock().wait(wakeup, 0) is False


def test_set_is_kept_until_cleared_and_a_second_set_is_harmless() -> None:
    wakeup = Wakeup()
    wakeup.set()
    wakeup.set()  # already set: no error (a plain lock released twice would raise)
    assert wakeup.is_set()
    assert wakeup.wait(0) is True
    assert wakeup.wait(10.0) is True  # returns at once, and stays set as an Event does
    assert wakeup.is_set()
    wakeup.clear()
    assert not wakeup.is_set()
    wakeup.clear()  # clearing a clear flag: no block, no error
    assert not wakeup.is_set()


def test_a_set_from_another_thread_ends_a_wait_with_no_timeout() -> None:
    wakeup = Wakeup()
    waiting = threading.Event()
    result: list[bool] = []

    def waiter() -> None:
        waiting.set()
        result.append(wakeup.wait())

    thread = threading.Thread(target=waiter)
    thread.start()
    waiting.wait()
    wakeup.set()
    thread.join(5.0)
    assert not thread.is_alive()
    assert result == [True]
    assert wakeup.is_set()


def test_a_set_during_the_wait_ends_it_before_its_timeout() -> None:
    wakeup = Wakeup()
    timer = threading.Timer(0.0, wakeup.set)
    timer.start()
    assert wakeup.wait(60.0) is True  # far sooner than 60 s, or the suite times out
    timer.join()


def test_a_fake_clock_waits_on_a_wakeup_as_on_an_event() -> None:
    clock = FakeClock(autojump=True)
    wakeup = Wakeup()
    before = clock.monotonic()
    assert clock.wait(wakeup, 2.5) is False
    assert clock.monotonic() == before + 2.5
    wakeup.set()
    assert clock.wait(wakeup, 2.5) is True
    assert clock.monotonic() == before + 2.5  # already set: no time passes
