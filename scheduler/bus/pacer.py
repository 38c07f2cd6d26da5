"""One writer thread for many software-paced lines: the shared pacer.

Each :class:`~scheduler.bus.arbiter.BusArbiter` stays the only writer of its line; what
is shared is the thread that runs their steps. A line whose port takes bytes at once
and never blocks for long (a pty, ``sim://``, ``loop://``) is stepped by the process's
one :class:`SharedPacer` thread instead of a thread of its own: it sleeps until the
soonest slot of all its lines, runs the step of every line that is due, and sleeps
again. Lines started together stay in phase (their slots are absolute deadlines), so
one wake-up serves several frames, and no two bus threads hand the interpreter lock
back and forth around every write: with 16 lines in one process each write returned
only ~100 us after it began under a profiler, the lock being taken by another bus
thread meanwhile. A real serial port (UART-paced: the UART keeps time, the thread
wakes once a frame with 4 ms to spare) and a network port (a device server that stops
reading would block the thread, and must not hold up other lines) keep their own
thread.

The pacer's thread waits on an event with the injected clock and never polls: a line
that is due wakes it through :meth:`SharedPacer.kick`. Timing within a sleep follows
:mod:`scheduler.bus.waker` (aim at the slot less the median oversleep, spin only a
short bounded stretch).
"""

from __future__ import annotations

import contextlib
import logging
import math
import sys
import threading
from typing import Protocol

from scheduler.bus.waker import WakeTuner
from scheduler.clock import Clock, SystemClock

log = logging.getLogger(__name__)

_STEP_FAILURE_PAUSE = 1.0
_EPSILON = 1e-9
_PR_SET_TIMERSLACK = 29  # linux/prctl.h
_TIMER_SLACK_NS = 1000
# A thread that holds the interpreter lock keeps it up to the switch interval while a
# writer thread woken for its slot waits (5 ms by default: more than half a frame time
# at 9600 baud). On bench/multibus.py, 16 buses fed by one producer thread on a loaded
# 2-vCPU VM, the worst bus reached 0.955 of its line at 5 ms and 0.986 at 0.5 ms.
SWITCH_INTERVAL = 0.0005


def tune_thread() -> None:
    """Ready the calling thread to keep time: timers that fire within 1 us instead of
    Linux's default 50 us of slack (the median oversleep of an 8 ms wait went from
    ~97 us to ~55 us on a 2-vCPU VM), and the process's interpreter-lock switch
    interval lowered to ``SWITCH_INTERVAL``."""
    if sys.getswitchinterval() > SWITCH_INTERVAL:
        sys.setswitchinterval(SWITCH_INTERVAL)
    if sys.platform != "linux":
        return
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_TIMERSLACK, _TIMER_SLACK_NS, 0, 0, 0)


class Paced(Protocol):
    """What the pacer asks of a line (an arbiter)."""

    url: str

    def paced_step(self) -> tuple[float | None, float | None]:
        """Do what is due; when to step next (None: on a kick) and the soonest a frame
        may start (None: no frame is waiting on the line's pace)."""
        ...


class SharedPacer:
    """Runs the steps of many lines on one thread."""

    _default: SharedPacer | None = None
    _default_lock = threading.Lock()

    def __init__(self, clock: Clock | None = None, *, threaded: bool = True) -> None:
        """``threaded=False``: no thread; a test steps the lines with :meth:`run_due`."""
        self.clock: Clock = clock or SystemClock()
        self._threaded = threaded
        self._lock = threading.Lock()
        self._stepping = threading.Lock()  # held while a line's step runs
        self._wake = threading.Event()
        self._lines: dict[Paced, tuple[float | None, float | None]] = {}
        self._kicked: set[Paced] = set()
        self._thread: threading.Thread | None = None
        self._tuner = WakeTuner(learn=isinstance(self.clock, SystemClock))

    @classmethod
    def default(cls) -> SharedPacer:
        """The process's pacer on the system clock (made on first use)."""
        with cls._default_lock:
            if cls._default is None:
                cls._default = cls()
            return cls._default

    @property
    def thread(self) -> threading.Thread | None:
        return self._thread

    def __len__(self) -> int:
        with self._lock:
            return len(self._lines)

    def add(self, line: Paced) -> None:
        """Step ``line`` from now on (its first step at once)."""
        with self._lock:
            self._lines[line] = (-math.inf, None)
            if self._threaded and (self._thread is None or not self._thread.is_alive()):
                self._thread = threading.Thread(target=self._run, name="bbv-bus pacer", daemon=True)
                self._thread.start()
        self._wake.set()

    def remove(self, line: Paced) -> None:
        """Stop stepping ``line``; returns once no step of it runs."""
        with self._lock:
            self._lines.pop(line, None)
            self._kicked.discard(line)
        if threading.current_thread() is not self._thread:
            with self._stepping:
                pass

    def kick(self, line: Paced) -> None:
        """Step ``line`` as soon as possible (something was submitted or cancelled)."""
        with self._lock:
            if line not in self._lines:
                return
            self._kicked.add(line)
        self._wake.set()

    def run_due(self) -> float | None:
        """Step every line that is due now; the soonest next step of any (None: only a
        kick can make anything happen). The thread's loop; tests call it by hand."""
        return self._run_due()[0]

    def _run_due(self) -> tuple[float | None, float | None]:
        """``run_due``, with the soonest-a-frame-may-start of the line due first."""
        now = self.clock.monotonic()
        with self._lock:
            kicked, self._kicked = self._kicked, set()
            due = [
                line
                for line, (at, _) in self._lines.items()
                if line in kicked or (at is not None and at <= now + _EPSILON)
            ]
        if due:
            with self._stepping:
                for line in due:
                    try:
                        plan = line.paced_step()
                    except Exception:
                        # A bug must not stop every line nor spin: log, pause this one.
                        log.exception("bus %s: arbiter step failed", line.url)
                        plan = (self.clock.monotonic() + _STEP_FAILURE_PAUSE, None)
                    with self._lock:
                        if line in self._lines:
                            self._lines[line] = plan
        with self._lock:
            if self._kicked:
                return -math.inf, None
            soonest: tuple[float | None, float | None] = (None, None)
            for at, earliest in self._lines.values():
                if at is not None and (soonest[0] is None or at < soonest[0]):
                    soonest = (at, earliest)
        return soonest

    def _run(self) -> None:
        if isinstance(self.clock, SystemClock):
            tune_thread()
        while True:
            self._wake.clear()
            soonest, earliest = self._run_due()
            with self._lock:
                if not self._lines:
                    self._thread = None
                    return
            self._sleep_until(soonest, earliest)

    def _sleep_until(self, soonest: float | None, earliest: float | None) -> None:
        if soonest is None:
            self.clock.wait(self._wake, None)
            return
        now = self.clock.monotonic()
        if earliest is not None and self._tuner.spin(earliest - now):
            while self.clock.monotonic() < earliest and not self._wake.is_set():
                pass
            return
        until = soonest if earliest is None else self._tuner.aim(soonest)
        timeout = until - now
        if timeout <= 0:
            return
        if not self.clock.wait(self._wake, timeout):
            self._tuner.overslept(self.clock.monotonic() - until)
