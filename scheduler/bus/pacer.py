"""One writer thread for many software-paced lines: the shared pacer.

Each :class:`~scheduler.bus.arbiter.BusArbiter` stays the only writer of its line; what
is shared is the thread that runs their steps. A line whose port takes bytes at once
and never blocks for long (a pty, ``sim://``, ``loop://``) is stepped by the process's
one :class:`SharedPacer` thread instead of a thread of its own, so that no two bus
threads hand the interpreter lock back and forth around every write. A real serial
port (UART-paced: the UART keeps time, the thread wakes once a frame with 4 ms to
spare) and a network port (a device server that stops reading would block the thread,
and must not hold up other lines) keep their own thread.

The thread waits on an event with the injected clock and never polls: a line that is
due wakes it through :meth:`SharedPacer.kick`. Each line's next step sits in a heap by
time (a learned lead before its next frame's slot, :mod:`scheduler.bus.waker`), so a
wake-up costs the lines it steps, not the lines it holds. The lines whose step has
come, and those whose step comes within ``JOIN`` after, are stepped together in three
rounds: each chooses its frame, the frames are written in the order of their slots
(each on the instant it may start), then each line books its own and tells its
listeners. Between two writes there is only the write: stepped one after the other
(60-100 us a step on a 2-vCPU VM), the last of 16 lines in phase wrote 1-1.5 ms after
the first, every slot, and fell behind its schedule. Lines in phase share a wake-up.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import logging
import math
import sys
import threading
from typing import Protocol

from scheduler.bus.waker import WakeTuner
from scheduler.clock import Clock, SystemClock, Wakeup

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
    """What the pacer asks of a line (an arbiter): a step in three parts."""

    url: str

    def paced_prepare(self, window: float) -> float | None:
        """Decide what is due, choosing a frame that may start within ``window``
        seconds; when that frame should start (it may be past), or None when no frame
        goes now."""
        ...

    def paced_emit(self) -> bool:
        """Write the chosen frame on its instant; False when it went back to the queue
        (a more urgent frame came meanwhile: the line asks to be stepped again)."""
        ...

    def paced_complete(self) -> tuple[float | None, float | None]:
        """Book what was written and tell the listeners; when to step next (None: on a
        kick), and when the next frame should start (None: nothing is queued)."""
        ...


# Heap entries: (time, version, line). Versions are drawn from one counter, and an entry
# is live while its version is the line's current one: each step, and a removal, makes
# the line's older entries stale.
_Entry = tuple[float, int, Paced]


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
        self._wake = Wakeup()
        self._versions: dict[Paced, int] = {}
        self._heap: list[_Entry] = []
        self._version = itertools.count()
        self._kicked: dict[Paced, None] = {}  # in kick order
        self._thread: threading.Thread | None = None
        self._tuner = WakeTuner(learn=isinstance(self.clock, SystemClock))
        self._aimed = False  # the last sleep ran its course: the heap's head is its aim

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
            return len(self._versions)

    def add(self, line: Paced) -> None:
        """Step ``line`` from now on (its first step at once)."""
        with self._lock:
            self._versions[line] = next(self._version)
            self._kicked[line] = None
            if self._threaded and (self._thread is None or not self._thread.is_alive()):
                self._thread = threading.Thread(target=self._run, name="bbv-bus pacer", daemon=True)
                self._thread.start()
        self._wake.set()

    def remove(self, line: Paced) -> None:
        """Stop stepping ``line``; returns once no step of it runs."""
        with self._lock:
            self._versions.pop(line, None)
            self._kicked.pop(line, None)
        if threading.current_thread() is not self._thread:
            with self._stepping:
                pass

    def kick(self, line: Paced) -> None:
        """Step ``line`` as soon as possible (something was submitted or cancelled)."""
        with self._lock:
            if line not in self._versions:
                return
            self._kicked[line] = None
        self._wake.set()

    def run_due(self) -> float | None:
        """Step every line that is due now (and those that come due meanwhile); the
        soonest next step of any (None: only a kick can make anything happen). The
        thread's loop; tests call it by hand.

        The lines due together are stepped in three rounds: every one chooses its
        frame, then the frames are written in the order of their times, then each line
        books its own. Between two writes there is then only the write."""
        aimed, self._aimed = self._aimed, False
        stepped: set[Paced] = set()
        window = self._tuner.window
        while True:
            lines, soonest = self._take_due(stepped)
            if not lines:
                return soonest
            stepped.update(lines)
            with self._stepping:
                chosen: list[tuple[float, int, Paced]] = []
                for order, line in enumerate(lines):
                    try:
                        target = line.paced_prepare(window)
                    except Exception:
                        self._failed(line)
                        continue
                    if target is None:
                        self._complete(line)
                    else:
                        chosen.append((target, order, line))
                chosen.sort()
                if chosen and aimed:
                    # The first write after a sleep that ran its course is its aim.
                    self._tuner.ready(chosen[0][0] - self.clock.monotonic())
                aimed = False
                written = []
                for _, _, line in chosen:
                    try:
                        line.paced_emit()
                    except Exception:
                        self._failed(line)
                    else:
                        written.append(line)
                for line in written:
                    self._complete(line)

    def _complete(self, line: Paced) -> None:
        try:
            until, target = line.paced_complete()
        except Exception:
            self._failed(line)
        else:
            self._schedule(line, until, target)

    def _failed(self, line: Paced) -> None:
        # A bug must not stop every line nor spin: log, pause this one.
        log.exception("bus %s: arbiter step failed", line.url)
        self._schedule(line, self.clock.monotonic() + _STEP_FAILURE_PAUSE, None)

    def _schedule(self, line: Paced, until: float | None, target: float | None) -> None:
        """Put the line's next step in the heap: a lead before its next frame's time."""
        step_at = self._tuner.step_at(until, target)
        with self._lock:
            if line in self._versions:
                version = next(self._version)
                self._versions[line] = version
                if step_at is not None:
                    heapq.heappush(self._heap, (step_at, version, line))

    def _take_due(self, stepped: set[Paced]) -> tuple[list[Paced], float | None]:
        """The lines to step now: the kicked ones, and those whose time has come or
        comes within the join, that this wake-up has not stepped yet (one that asks
        again at once waits for the next), in the order of their times. With none, when
        the next step is due (-inf: a line stepped in this wake-up was kicked again;
        None: only a kick can make anything happen)."""
        with self._lock:
            lines = [line for line in self._kicked if line not in stepped]
            for line in lines:
                del self._kicked[line]
            now = self.clock.monotonic() + _EPSILON
            if lines or ((head := self._head()) is not None and head <= now):
                now += self._tuner.join  # the lines close behind join this round
            heap = self._heap
            while (head := self._head()) is not None and head <= now:
                line = heap[0][2]
                if line in stepped:
                    break
                heapq.heappop(heap)
                if line not in lines:
                    lines.append(line)
            if lines:
                return lines, None
            return [], -math.inf if self._kicked else self._head()

    def _head(self) -> float | None:
        """The soonest live step time (stale entries dropped). Lock held."""
        heap, versions = self._heap, self._versions
        while heap:
            at, version, line = heap[0]
            if versions.get(line) == version:
                return at
            heapq.heappop(heap)
        return None

    def _run(self) -> None:
        if isinstance(self.clock, SystemClock):
            tune_thread()
        while True:
            self._wake.clear()
            soonest = self.run_due()
            if not self._versions:  # read without the lock first: one lock less a wake-up
                with self._lock:
                    if not self._versions:
                        self._thread = None
                        return
            self._sleep_until(soonest)

    def _sleep_until(self, soonest: float | None) -> None:
        if soonest is None:
            self.clock.wait(self._wake, None)
            return
        timeout = soonest - self.clock.monotonic()
        if timeout <= 0:
            return
        self._aimed = not self.clock.wait(self._wake, timeout)
