"""The bus arbiter: the single writer of one telemetry line.

One :class:`BusArbiter` per line per process (a second one for the same port raises
:class:`~scheduler.errors.SecondWriterError`). Callers ``submit`` commands from any
thread; one thread of the arbiter's own puts them on the wire, paced from computed wire
time, by lane and deadline (see :mod:`scheduler.bus.core` for the decisions and
:mod:`scheduler.bus.pacing` for the arithmetic). That thread waits on an event with the
injected clock, so an idle line costs no CPU. How it times each write depends on the
port (:mod:`scheduler.bus.waker`): on a real serial port it keeps the UART's transmit
buffer one frame ahead and lets the UART pace; on a pty or a network port it sleeps to
the slot on absolute deadlines. ``stats().pacing`` says which. Software-paced local
ports (ptys, ``sim://``, ``loop://``) are stepped by the process's one shared pacer
thread rather than a thread each (:mod:`scheduler.bus.pacer`); it is still one writer
per line. A test drives the same steps by hand with ``pump()`` on a fake clock.

Submissions never wake the thread for nothing: it is woken only when a new frame could
leave (or expire) before the time it already planned to wake.

A port that vanishes is an event, not a crash: the arbiter reports it (``state`` and a
:class:`~scheduler.bus.events.PortEvent`), keeps the queue, reopens with capped
exponential back-off, and resumes; frames whose deadline passed meanwhile are dropped
by the late policy, and the rest leave at line pace, never as a burst.

::

    with BusArbiter("/dev/ttyUSB0") as bus:
        bus.submit(1, GotoPreset(3))
        bus.submit(1, Stop(), lane=Lane.SAFETY).wait(1.0)
"""

from __future__ import annotations

import logging
import math
import threading
import weakref
from collections.abc import Callable, Mapping
from types import TracebackType

from scheduler.bus import pacing
from scheduler.bus.core import DEFAULT_CAPACITY, DEFAULT_REPEAT_GAP, EPSILON, BusCore, Send, Wait
from scheduler.bus.events import BusEvent, DropReason, LatePolicy, Listener, PortEvent, PortState
from scheduler.bus.lanes import Lane
from scheduler.bus.pacer import SharedPacer, tune_thread
from scheduler.bus.queue import QueuedFrame
from scheduler.bus.stats import BusStats
from scheduler.bus.ticket import Ticket
from scheduler.bus.transport import (
    DEFAULT_WRITE_TIMEOUT,
    Transport,
    TransportFactory,
    is_device_path,
    normalise_url,
    open_transport,
)
from scheduler.bus.waker import WRITE_GUARD, Pacing, WakeTuner, uart_handover, uart_wire_free
from scheduler.clock import Clock, SystemClock, Wakeup
from scheduler.errors import BusError, QueueFullError, SecondWriterError
from scheduler.protocol import Command
from scheduler.protocol.frame import check_address

log = logging.getLogger(__name__)

_STEP_FAILURE_PAUSE = 1.0

_writers: weakref.WeakValueDictionary[str, BusArbiter] = weakref.WeakValueDictionary()
_writers_lock = threading.Lock()


def _claim(key: str, arbiter: BusArbiter) -> None:
    with _writers_lock:
        holder = _writers.get(key)
        if holder is not None and not holder.closed:
            raise SecondWriterError(
                f"{key} already has a bus arbiter in this process (one writer per line)"
            )
        _writers[key] = arbiter


def _release(key: str, arbiter: BusArbiter) -> None:
    with _writers_lock:
        if _writers.get(key) is arbiter:
            del _writers[key]


class BusArbiter:
    """The one writer of a line: queue, pace, prioritise, repeat stops, report.

    ``port`` is a URL or device path (opened with :func:`open_transport`), or a factory
    returning an open :class:`Transport` (called again to reopen after a loss; pass
    ``name`` so that two factories for one line collide as they should).
    """

    def __init__(
        self,
        port: str | TransportFactory,
        fmt: pacing.LineFormat | None = None,
        clock: Clock | None = None,
        *,
        name: str | None = None,
        extra_gap: float = 0.0,
        address_gap: float = 0.0,
        slack: float = pacing.DEFAULT_SLACK,
        capacity: int = DEFAULT_CAPACITY,
        redundancy: Mapping[str, int] | None = None,
        repeat_gap: float = DEFAULT_REPEAT_GAP,
        late_policy: LatePolicy = LatePolicy.DROP,
        retry_initial: float = 0.5,
        retry_max: float = 10.0,
        stats_window: float = 10.0,
        write_timeout: float = DEFAULT_WRITE_TIMEOUT,
        poll: bool | None = None,
        pacing_mode: Pacing | str | None = None,
        pacer: SharedPacer | bool | None = None,
    ) -> None:
        """``poll`` tunes the timed wake-ups to the system's timers (on by default with
        the system clock); ``pacing_mode`` forces ``"software"`` or ``"uart"`` pacing
        (by default: UART on a serial port whose driver reports its output buffer,
        software elsewhere). ``pacer`` says who runs the steps once started: a
        :class:`SharedPacer`, True for the process's one, False for a thread of this
        arbiter's own; by default the shared one for a software-paced local port (a
        pty, ``sim://``, ``loop://``) on the system clock, an own thread otherwise."""
        self.fmt = fmt or pacing.LineFormat()
        self._clock: Clock = clock or SystemClock()
        if isinstance(port, str):
            url = port.strip()
            self._factory: TransportFactory = lambda: open_transport(
                url, self.fmt, write_timeout=write_timeout
            )
            label, key = name or url, normalise_url(url)
        else:
            self._factory = port
            label = name or f"<transport factory {id(port):#x}>"
            key = normalise_url(name) if name else label
        if not 0 < retry_initial <= retry_max:
            raise BusError(
                f"retry back-off must be 0 < initial <= max, got {retry_initial}, {retry_max}"
            )
        self.url = label
        self._key = key
        self._core = BusCore(
            self.fmt,
            extra_gap=extra_gap,
            address_gap=address_gap,
            slack=slack,
            capacity=capacity,
            redundancy=redundancy,
            repeat_gap=repeat_gap,
            late_policy=late_policy,
            stats_window=stats_window,
        )
        self._retry_initial, self._retry_max = retry_initial, retry_max
        self._lock = threading.Lock()
        self._wake = Wakeup()
        self._idle = threading.Event()
        self._idle.set()
        self._waiters: set[threading.Event] = set()
        self._listeners: tuple[Listener, ...] = ()  # replaced, never changed in place
        self._transport: Transport | None = None
        self._state = PortState.CLOSED
        self._in_flight: QueuedFrame | None = None
        self._thread: threading.Thread | None = None
        self._stopping = False
        self.closed = False
        self._retry_at = 0.0
        self._retry_delay = retry_initial
        self._attempt = 0
        self._tuner = WakeTuner(
            learn=isinstance(self._clock, SystemClock) if poll is None else poll
        )
        self._pacing_request = None if pacing_mode is None else Pacing(pacing_mode)
        self._pacing = Pacing.SOFTWARE
        self._wire_free = -math.inf  # UART pacing: when the last queued frame has left
        self._pacer_request = pacer
        self._pacer: SharedPacer | None = None
        # The step in progress (see _prepare, _emit, _complete).
        self._chosen: Send | None = None
        self._line_start: float | None = None
        self._written: tuple[float, float] | None = None
        self._write_error: BaseException | None = None
        self._next: tuple[float | None, float | None] = (None, None)
        self._ready_slack: float | None = None  # the last step's: see WakeTuner.ready
        # The thread's plan, made atomically with its decision: awake (it will decide
        # again before sleeping), or asleep until a time (None: until woken).
        self._awake = True
        self._sleep_target: float | None = None
        _claim(self._key, self)

    # Properties ------------------------------------------------------------------

    @property
    def state(self) -> PortState:
        return self._state

    @property
    def frame_time(self) -> float:
        """Seconds one 8-byte frame occupies the wire."""
        return self.fmt.frame_time()

    @property
    def slot(self) -> float:
        """Seconds from frame start to frame start when saturated (frame time + extra gap)."""
        return self._core.slot

    @property
    def pacing(self) -> Pacing:
        """Who keeps frames apart on the open port: the UART's buffer, or this thread."""
        return self._pacing

    @property
    def running(self) -> bool:
        if self._pacer is not None:
            return True
        return self._thread is not None and self._thread.is_alive()

    @property
    def shared(self) -> bool:
        """Whether the process's shared pacer runs this line's steps."""
        return self._pacer is not None

    # Life cycle -----------------------------------------------------------------------

    def open(self, *, require_port: bool = True) -> None:
        """Open the port without starting the thread (``start`` does both).

        With ``require_port=False`` a port that cannot be opened yet is treated as lost:
        the arbiter keeps retrying with back-off instead of raising.
        """
        self._check_open()
        if self._state is not PortState.CLOSED:
            return
        now = self._clock.monotonic()
        self._core.stats.started(now)
        try:
            transport = self._factory()
        except Exception as err:
            if require_port:
                raise
            with self._lock:
                self._lose(err, now)
            return
        with self._lock:
            self._attach(transport)
            self._core.note(PortEvent(now, self._clock.now(), self.url, PortState.OPEN))

    def start(self, *, require_port: bool = True) -> BusArbiter:
        """Open the port and start the writer thread; returns self."""
        self.open(require_port=require_port)
        if self._thread is None and self._pacer is None:
            pacer = self._choose_pacer()
            if pacer is not None:
                self._pacer = pacer
                pacer.add(self)
                return self
            self._thread = threading.Thread(
                target=self._run, name=f"bbv-bus {self.url}", daemon=True
            )
            self._thread.start()
        return self

    def close(self, *, drain: bool = True, timeout: float | None = 5.0) -> None:
        """Stop: with ``drain``, first let the queue empty (at most ``timeout`` seconds);
        whatever is left is dropped (DropReason.CLOSED). The port is then closed and the
        line is free for another arbiter."""
        if self.closed:
            return
        current = threading.current_thread()
        if drain and self.running and not self._on_writer_thread():
            self._clock.wait(self._idle, timeout)
        self._stopping = True
        self._wake.set()
        if self._pacer is not None:
            self._pacer.remove(self)
        if self._thread is not None and self._thread is not current:
            self._thread.join()
        with self._lock:
            now, wall = self._clock.monotonic(), self._clock.now()
            self._core.drop_all(DropReason.CLOSED, now, wall)
            self._close_transport()
            if self._state is not PortState.CLOSED:
                self._core.note(PortEvent(now, wall, self.url, PortState.CLOSED))
            self._state = PortState.CLOSED
            self.closed = True
            self._idle.set()
        _release(self._key, self)
        self._dispatch()
        self._notify_room()

    def __enter__(self) -> BusArbiter:
        try:
            return self.start()
        except BaseException:
            self.close(drain=False)
            raise

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(drain=exc_type is None)

    # The API -------------------------------------------------------------------------

    def submit(
        self,
        address: int,
        command: Command,
        *,
        lane: Lane = Lane.SCHEDULED,
        not_before: float | None = None,
        latest: float | None = None,
        tag: str | None = None,
        block: bool = True,
        timeout: float | None = None,
        coalesce: bool = True,
        copies: int | None = None,
    ) -> Ticket:
        """Queue ``command`` for ``address`` (1-96).

        ``not_before`` and ``latest`` are monotonic seconds on the arbiter's clock (now,
        and no deadline, by default). A full lane blocks up to ``timeout`` seconds
        (forever when None) or, with ``block=False``, raises QueueFullError at once.
        ``coalesce=False`` keeps this frame from replacing or being replaced;
        ``copies`` overrides the redundancy configured for its kind.
        """
        check_address(address)
        if not isinstance(command, Command):
            raise BusError(f"not a command: {command!r}")
        start = self._clock.monotonic()
        not_before = start if not_before is None else not_before
        for name, value in (("not_before", not_before), ("latest", latest)):
            if value is not None and not math.isfinite(value):
                raise BusError(f"{name} must be a finite monotonic time, got {value}")
        item = self._core.make_item(
            address,
            command,
            lane=Lane(lane),
            not_before=not_before,
            latest=latest,
            tag=tag,
            clock=self._clock,
            coalesce=coalesce,
            copies=copies,
        )
        deadline = None if timeout is None else start + timeout
        while True:
            with self._lock:
                self._check_open()
                now = self._clock.monotonic()
                if self._core.admits(item, now):
                    self._core.enqueue(item, now, self._clock.now)
                    if self._idle.is_set():
                        self._idle.clear()
                    wake = self._needs_wake(item, now)
                    break
                remaining = None if deadline is None else deadline - now
                if not block or (remaining is not None and remaining <= 0):
                    raise QueueFullError(
                        f"queue of lane {item.lane.name.lower()} on {self.url} is full "
                        f"({self._core.queue.capacity} frames)"
                    )
                room = threading.Event()
                self._waiters.add(room)
            try:
                self._clock.wait(room, remaining)
            finally:
                with self._lock:
                    self._waiters.discard(room)
        if wake:
            self._kick()
        return item.ticket

    def cancel(self, what: str | Callable[[QueuedFrame], bool]) -> int:
        """Drop queued frames whose tag starts with ``what`` (or that ``what`` accepts).

        The frame on the wire is past recall. Returns how many frames were dropped."""
        match: Callable[[QueuedFrame], bool]
        if isinstance(what, str):
            prefix = what

            def match(item: QueuedFrame) -> bool:
                return item.tag is not None and item.tag.startswith(prefix)

        else:
            match = what
        with self._lock:
            count = self._core.cancel(match, self._clock.monotonic(), self._clock.now())
            self._update_idle()
        self._notify_room()
        self._kick()
        return count

    def receive(self, size: int, timeout: float) -> bytes:
        """Up to ``size`` bytes the port has received (a REPORT POSITION answer on the
        return pair), fewer or none once ``timeout`` seconds pass.

        This is the line's read side: it never writes, so it does not compete with the
        writer thread (serial ports, sockets and ``sim://`` read and write
        independently). A port that fails raises PortLostError; a closed or lost
        arbiter raises BusError."""
        transport = self._transport
        if self.closed or transport is None or self._state is not PortState.OPEN:
            raise BusError(f"the port {self.url} is not open ({self._state.value})")
        return transport.read(size, timeout)

    def stats(self) -> BusStats:
        with self._lock:
            return self._core.snapshot(self._clock.monotonic(), self.url, self._state, self._pacing)

    def add_listener(self, listener: Listener) -> None:
        """Call ``listener(event)`` for every SentFrame, DroppedFrame and PortEvent."""
        with self._lock:
            self._listeners = (*self._listeners, listener)

    def remove_listener(self, listener: Listener) -> None:
        with self._lock:
            if listener in self._listeners:
                listeners = list(self._listeners)
                listeners.remove(listener)
                self._listeners = tuple(listeners)

    # One step ---------------------------------------------------------------------------

    def pump(self, window: float = 0.0) -> float | None:
        """Do what is due now (send at most one frame, or retry the port); return the
        monotonic time the next step is due, or None when only a submission can make
        anything happen. With a ``window``, a frame that may start within that many
        seconds is chosen now and written on its instant, as the thread does. The
        thread runs the same step; tests call this by hand on a fake clock (never while
        the thread runs)."""
        if self.running and not self._on_writer_thread():
            raise BusError(f"the arbiter for {self.url} runs its own thread: do not pump it")
        return self._step(window)[0]

    def _step(self, window: float = 0.0) -> tuple[float | None, float | None]:
        """One step (prepare, emit, complete); when to step next, and when the next
        frame should start (None: nothing is queued)."""
        while self._prepare(window) is not None and not self._emit():
            pass  # a more urgent frame came while the chosen one waited: choose again
        return self._complete()

    # A step comes in three parts, so that the shared pacer can choose the frames of
    # every line that is due before it writes any of them, and book them after: the
    # writes of lines in phase then follow each other within microseconds.

    def _prepare(self, window: float) -> float | None:
        """Decide what is due now, choosing a frame that may start within ``window``
        seconds; when that frame should start (it may be past), or None when none goes
        now (``_complete`` then says when to step next)."""
        self._chosen = None
        self._written = None
        self._write_error = None
        self._ready_slack = None
        self._next = (None, None)
        now = self._clock.monotonic()
        if self._state is PortState.CLOSED:
            raise BusError(f"the arbiter for {self.url} is not open")
        if self._state is PortState.LOST:
            next_at = self._while_lost(now)
            if next_at is not None:
                self._next = (next_at, None)
                return None
            now = self._clock.monotonic()
        uart = self._pacing is Pacing.UART
        line_now = now
        if uart:
            free = self._uart_free(now)
            if free is None:
                self._next = (self._clock.monotonic(), None)  # the port failed: lost next
                return None
            if free - now > self.frame_time + EPSILON:
                # More than a frame still queued in the driver (a burst from elsewhere,
                # a stalled adapter): let it drain to one before adding another.
                resume = free - self.frame_time
                with self._lock:
                    self._plan(resume)
                self._finish_step()
                self._next = (resume, None)
                return None
            # A frame handed over now starts when the wire frees: that is its "now".
            line_now = max(now, free)
            window = 0.0
        with self._lock:
            self._awake = True
            action = self._core.next_action(line_now, self._clock.now, window)
            if isinstance(action, Send):
                self._in_flight = action.item
            else:
                self._update_idle()
                self._plan(action.until)
        if not isinstance(action, Send):
            self._finish_step()
            self._next = (action.until, action.target)
            return None
        self._chosen = action
        self._line_start = line_now if uart else None
        if not uart:
            self._ready_slack = action.target - self._clock.monotonic()
        return action.target

    def _emit(self) -> bool:
        """Write the chosen frame on its instant (spinning up to it); False when a more
        urgent frame was queued meanwhile: the chosen one is back in the queue."""
        send = self._chosen
        if send is None:
            return True
        if self._line_start is None and not self._hold_until(send):
            self._chosen = None
            self._next = (self._clock.monotonic(), None)
            return False
        transport = self._transport
        began = self._clock.monotonic()
        try:
            if transport is None:
                raise BusError(f"port {self.url} is not open")
            transport.write(send.item.data)
        except Exception as err:
            self._write_error = err
            return True
        self._written = (began, self._clock.monotonic())
        return True

    def _complete(self) -> tuple[float | None, float | None]:
        """Book the frame written (or the port's loss) and tell the listeners; when to
        step next, and when the next frame should start."""
        send, self._chosen = self._chosen, None
        if send is None:
            return self._next
        written, self._written = self._written, None
        if written is None:
            err = self._write_error or BusError(f"port {self.url}: the frame was not written")
            self._write_error = None
            with self._lock:
                self._in_flight = None
                self._core.requeue(send.item)
                self._lose(err, self._clock.monotonic())
            self._finish_step()
            return self._clock.monotonic(), None  # the lost branch next
        began, ended = written
        line_start = self._line_start
        if line_start is not None:
            # A write that blocked may have put the bytes out only as it returned.
            start = line_start if ended - began <= self._core.tolerance else max(line_start, ended)
            began = ended = start
            self._wire_free = start + self.frame_time
        with self._lock:
            self._in_flight = None
            self._core.commit(send, began, ended, self._clock.now())
            self._update_idle()
            if line_start is None:
                # The spacing floor keeps the next frame at least (1 - slack) slots off:
                # the next step is a wait, known without deciding again.
                after = self._core.next_wait()
            else:
                # The UART paces the frame just queued; look again half a frame before
                # it leaves the wire. A submission meanwhile could not start sooner.
                after = Wait(uart_handover(self._wire_free, self.frame_time))
            self._plan(after.until)
            events, listeners = self._core.take_events(), self._listeners
        self._deliver(events, listeners)
        self._notify_room()
        return after.until, after.target

    def _hold_until(self, action: Send) -> bool:
        """Wait, spinning, until the chosen frame may start (at most the decision
        window); whether it still goes: a more urgent frame queued meanwhile takes its
        place."""
        if isinstance(self._clock, SystemClock):
            at = action.at + WRITE_GUARD
            monotonic = self._clock.monotonic
            if monotonic() >= at:
                return True  # the step came after it: nothing was held
            while monotonic() < at:
                pass
        else:
            remaining = action.at - self._clock.monotonic()
            if remaining <= 0:
                return True
            self._clock.sleep(remaining)  # an injected clock's wait
        # Read without the lock first (a few ints): a frame queued just after this look
        # waits as if it had come just after the write.
        if not self._core.preempted(action):
            return True
        with self._lock:
            if not self._core.preempted(action):
                return True
            self._in_flight = None
            self._core.requeue(action.item)
        return False

    def _uart_free(self, now: float) -> float | None:
        """When the UART's transmit buffer will be empty, from its ``out_waiting``; None
        when asking failed (the port is then lost)."""
        transport = self._transport
        try:
            if transport is None:
                raise BusError(f"port {self.url} is not open")
            backlog = int(transport.out_waiting())  # type: ignore[attr-defined]
        except Exception as err:
            with self._lock:
                self._lose(err, self._clock.monotonic())
            self._finish_step()
            return None
        # A driver that passes bytes on to an adapter's own FIFO reports them gone
        # early; the wire is busy until the last frame's computed end all the same.
        return max(uart_wire_free(now, backlog, self.fmt.byte_time), self._wire_free)

    def _while_lost(self, now: float) -> float | None:
        """Retry the port when due; the next step's time, or None once it is back."""
        if now + EPSILON < self._retry_at:
            with self._lock:
                expiry = self._core.expire(now, self._clock.now())
                self._update_idle()
                next_at = self._retry_at if expiry is None else min(expiry, self._retry_at)
                self._plan(next_at)
            self._finish_step()
            return next_at
        self._attempt += 1
        try:
            transport = self._factory()
        except Exception as err:
            with self._lock:
                self._core.stats.reopen_attempts += 1
                self._retry_delay = min(self._retry_delay * 2, self._retry_max)
                # From the failure's end: an open that timed out may have taken seconds.
                self._retry_at = self._clock.monotonic() + self._retry_delay
                self._core.note(
                    PortEvent(
                        now,
                        self._clock.now(),
                        self.url,
                        PortState.LOST,
                        error=str(err),
                        attempt=self._attempt,
                        retry_at=self._retry_at,
                    )
                )
            self._finish_step()
            # Not straight to sleep until the retry: a frame's deadline may come first
            # (a manual command is dropped at its deadline, not held for the port).
            return self._while_lost(self._clock.monotonic())
        with self._lock:
            self._core.stats.reopen_attempts += 1
            self._attach(transport)
            self._core.note(
                PortEvent(now, self._clock.now(), self.url, PortState.OPEN, attempt=self._attempt)
            )
        log.info("bus %s: port back after %d attempt(s)", self.url, self._attempt)
        return None

    def _lose(self, err: BaseException, now: float) -> None:
        """The port failed: close it and schedule the first reopen. Lock held."""
        self._close_transport()
        self._state = PortState.LOST
        self._core.stats.port_losses += 1
        self._attempt = 0
        self._retry_delay = self._retry_initial
        self._retry_at = now + self._retry_delay
        message = str(err) or type(err).__name__
        self._core.note(
            PortEvent(
                now,
                self._clock.now(),
                self.url,
                PortState.LOST,
                error=message,
                retry_at=self._retry_at,
            )
        )
        log.warning("bus %s: %s; reopening with back-off", self.url, message)

    # The thread ---------------------------------------------------------------------------

    def paced_prepare(self, window: float) -> float | None:
        """The first part of a step for the shared pacer (see
        :class:`~scheduler.bus.pacer.Paced`)."""
        if self._stopping:
            self._chosen, self._next = None, (None, None)
            return None
        return self._prepare(window)

    def paced_emit(self) -> bool:
        return self._emit()

    def paced_complete(self) -> tuple[float | None, float | None]:
        return self._complete()

    def _run(self) -> None:
        if isinstance(self._clock, SystemClock):
            tune_thread()
        aimed = False
        while not self._stopping:
            self._wake.clear()
            try:
                next_at, target = self._step(self._tuner.window)
            except Exception:
                # A bug must not kill the line's only writer, nor spin: log and pause.
                log.exception("bus %s: arbiter step failed", self.url)
                next_at, target = self._clock.monotonic() + _STEP_FAILURE_PAUSE, None
            if aimed:
                self._tuner.ready(self._ready_slack)
            if self._stopping:
                break
            aimed = self._sleep_until(self._tuner.step_at(next_at, target))

    def _sleep_until(self, step_at: float | None) -> bool:
        """Sleep until ``step_at`` or a wake; whether the sleep ran its course (the
        next step is then the one it was aimed at)."""
        if step_at is None:
            self._clock.wait(self._wake, None)
            return False
        timeout = step_at - self._clock.monotonic()
        if timeout <= 0:
            return False
        return not self._clock.wait(self._wake, timeout)

    # Internals ------------------------------------------------------------------------

    def _plan(self, until: float | None) -> None:
        """Record that the thread will sleep until ``until``. Lock held."""
        self._awake = False
        self._sleep_target = until

    def _needs_wake(self, item: QueuedFrame, now: float) -> bool:
        """Whether a new item could go (or expire) before the thread's planned wake-up;
        waking it for nothing would cost a timer wake-up's jitter. Lock held."""
        if self._awake:
            return False  # it decides again before it sleeps, and will see the item
        target = self._sleep_target
        if target is None:
            return True
        if item.latest is not None and item.latest < target:
            return True
        return self._core.soonest_start(item, now) < target - self._core.tolerance - EPSILON

    def _kick(self) -> None:
        """Have the writer decide again now."""
        if self._pacer is not None:
            self._pacer.kick(self)
        else:
            self._wake.set()

    def _on_writer_thread(self) -> bool:
        current = threading.current_thread()
        if self._pacer is not None:
            return current is self._pacer.thread
        return current is self._thread

    def _choose_pacer(self) -> SharedPacer | None:
        request = self._pacer_request
        if isinstance(request, SharedPacer):
            return request
        if request is None:
            scheme = self._key.partition("://")[0] if "://" in self._key else ""
            local = is_device_path(self._key) or scheme in ("sim", "loop")
            request = (
                isinstance(self._clock, SystemClock) and self._pacing is Pacing.SOFTWARE and local
            )
        return SharedPacer.default() if request else None

    def _attach(self, transport: Transport) -> None:
        """Take an opened port and choose its pacing. Lock held."""
        self._transport = transport
        self._state = PortState.OPEN
        self._wire_free = -math.inf
        uart = bool(getattr(transport, "uart_paced", False))
        if self._pacing_request is not None:
            uart = self._pacing_request is Pacing.UART and hasattr(transport, "out_waiting")
        self._pacing = Pacing.UART if uart else Pacing.SOFTWARE

    def _check_open(self) -> None:
        if self.closed or self._stopping:
            raise BusError(f"the arbiter for {self.url} is closed")

    def _close_transport(self) -> None:
        transport, self._transport = self._transport, None
        if transport is not None:
            transport.close()

    def _update_idle(self) -> None:
        # Event.set/clear take the event's lock: only on a change (several per frame).
        idle = not len(self._core.queue) and self._in_flight is None
        if idle != self._idle.is_set():
            if idle:
                self._idle.set()
            else:
                self._idle.clear()

    def _finish_step(self) -> None:
        self._dispatch()
        self._notify_room()

    def _dispatch(self) -> None:
        with self._lock:
            events = self._core.take_events()
            listeners = self._listeners
        self._deliver(events, listeners)

    def _deliver(self, events: list[BusEvent], listeners: tuple[Listener, ...]) -> None:
        for event in events:
            for listener in listeners:
                try:
                    listener(event)
                except Exception:
                    log.exception("bus %s: listener %r failed", self.url, listener)

    def _notify_room(self) -> None:
        # A submitter adds its event under the lock before it sleeps, and the room it
        # waits for was made under the lock before this: an empty set here is safe.
        if not self._waiters:
            return
        with self._lock:
            waiters = list(self._waiters)
        for room in waiters:
            room.set()
