"""Many simulated receivers on one RS422 line, and the registry of named lines.

A :class:`SimLine` takes the bytes a controller writes (in any chunks), hunts frames
with :class:`scheduler.protocol.FrameReader`, and hands each to the receiver at its
address, stamped with the line's clock. It records every frame it saw in
``received``. Like a real multi-drop line:

- a frame for an address with no receiver is recorded (``delivered=False``) and
  otherwise ignored;
- bytes that make no frame (noise, a bad checksum) are dropped silently, but
  counted; frames whose STX and ETX are in place but whose checksum fails are
  counted as ``bad_checksums``;
- a lawful-looking frame the codec refuses (pan left and right together, ...) is
  recorded with its error and not acted on;
- REPORT POSITION answers go onto the return pair, read with :meth:`SimLine.read`.

Bytes written at settings other than 9600 8N1 would reach a real receiver as
framing errors, so they are counted as garbage and never decoded.

``SimLine.named(name)`` gives every opener in a process the same line, so an engine
that opens ``sim://yard`` and a test that inspects it see one wire.
"""

from __future__ import annotations

import re
import threading
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from scheduler.clock import Clock, SystemClock
from scheduler.errors import FrameError, TransportError
from scheduler.protocol import ETX, FRAME_LEN, STX, Command, Frame, FrameReader, Garbage, decode
from scheduler.protocol.frame import xor_checksum
from scheduler.sim.addresses import format_addresses
from scheduler.sim.receiver import Receiver, ReceiverState

ALL_ADDRESSES = range(1, 97)


@dataclass(frozen=True, slots=True)
class Reception:
    """One frame the line carried: when, to whom, what it said.

    ``delivered`` is False when no receiver has the address or the codec refused
    the frame (then ``command`` is None and ``error`` says why).
    """

    at: float
    address: int
    command: Command | None
    frame: Frame
    delivered: bool = True
    error: str | None = None


@dataclass(frozen=True, slots=True)
class TraceEvent:
    """What happened on the line, for printing.

    ``kind`` is one of: command (a receiver acted), ignored (a receiver ignored it),
    report (a receiver answered REPORT POSITION), unaddressed (no receiver at that
    address), unlawful (the codec refused the frame), garbage (bytes that made no
    frame).
    """

    at: float
    kind: str
    text: str
    address: int | None = None
    frame: Frame | None = None
    command: Command | None = None
    data: bytes = b""


@dataclass(frozen=True, slots=True)
class LineStats:
    frames: int
    delivered: int
    unaddressed: int
    unlawful: int
    ignored: int
    garbage_bytes: int
    bad_checksums: int
    reports: int


TraceFn = Callable[[TraceEvent], None]
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*\Z")


class SimLine:
    """Receivers at ``addresses`` (1-96) on one line. Thread-safe."""

    def __init__(
        self,
        addresses: Iterable[int] = ALL_ADDRESSES,
        *,
        clock: Clock | None = None,
        trace: TraceFn | None = None,
        name: str | None = None,
        history: int | None = None,
    ) -> None:
        self.clock: Clock = clock or SystemClock()
        self.trace = trace
        self.name = name
        self._receivers = {a: Receiver(a) for a in sorted(set(addresses))}
        self._lock = threading.RLock()
        self._readable = threading.Condition(self._lock)
        self._reader = FrameReader()
        self._received: deque[Reception] = deque(maxlen=history)
        self._answers = bytearray()
        self._garbage_tail = b""
        self._frames = self._delivered = self._unaddressed = self._unlawful = 0
        self._ignored = self._garbage_bytes = self._bad_checksums = self._reports = 0

    # -- registry --------------------------------------------------------------

    @classmethod
    def named(
        cls, name: str, addresses: Iterable[int] | None = None, *, clock: Clock | None = None
    ) -> SimLine:
        """The process-wide line called ``name``, made on first use.

        ``addresses`` (default 1-96) must match an existing line's; ``clock``, if
        given, is attached to the line (so a test can hand it a fake clock before an
        engine opens ``sim://name``).
        """
        if not _NAME.match(name):
            raise TransportError(f"sim line name {name!r} must be letters, digits, '.', '_' or '-'")
        wanted = tuple(sorted(set(addresses))) if addresses is not None else None
        with _REGISTRY_LOCK:
            line = _REGISTRY.get(name)
            if line is None:
                line = cls(wanted or ALL_ADDRESSES, clock=clock, name=name)
                _REGISTRY[name] = line
                return line
        if wanted is not None and wanted != line.addresses:
            raise TransportError(
                f"sim://{name} already has receivers {format_addresses(line.addresses)}, "
                f"not {format_addresses(wanted)}"
            )
        if clock is not None:
            line.clock = clock
        return line

    # -- inspection ------------------------------------------------------------

    @property
    def addresses(self) -> tuple[int, ...]:
        return tuple(self._receivers)

    @property
    def receivers(self) -> Mapping[int, Receiver]:
        return MappingProxyType(self._receivers)

    @property
    def received(self) -> list[Reception]:
        """Every frame seen (up to ``history`` of the latest), in order."""
        with self._lock:
            return list(self._received)

    def commands(self, address: int) -> list[Command]:
        """The lawful commands delivered to ``address``, in order."""
        with self._lock:
            return [
                r.command
                for r in self._received
                if r.address == address and r.delivered and r.command is not None
            ]

    def state(self, address: int, at: float | None = None) -> ReceiverState:
        """The receiver at ``address`` at ``at`` (default: the line clock's now)."""
        with self._lock:
            receiver = self._receivers.get(address)
            if receiver is None:
                raise KeyError(f"no receiver at address {address} on this line")
            return receiver.state_at(self.clock.monotonic() if at is None else at)

    def states(self, at: float | None = None) -> dict[int, ReceiverState]:
        with self._lock:
            when = self.clock.monotonic() if at is None else at
            return {a: r.state_at(when) for a, r in self._receivers.items()}

    def stats(self) -> LineStats:
        with self._lock:
            return LineStats(
                frames=self._frames,
                delivered=self._delivered,
                unaddressed=self._unaddressed,
                unlawful=self._unlawful,
                ignored=self._ignored,
                garbage_bytes=self._garbage_bytes,
                bad_checksums=self._bad_checksums,
                reports=self._reports,
            )

    # -- the wire --------------------------------------------------------------

    def write(self, data: bytes, *, framing_ok: bool = True) -> int:
        """Put bytes on the line; receivers act on every complete frame at once.

        ``framing_ok=False`` says the sender's port is not at 9600 8N1.
        """
        with self._lock:
            at = self.clock.monotonic()
            if not framing_ok:
                self._garbage(at, Garbage(bytes(data)), "at the wrong line settings (not 9600 8N1)")
                return len(data)
            for item in self._reader.feed(bytes(data)):
                if isinstance(item, Garbage):
                    self._garbage(at, item, "skipped")
                else:
                    self._garbage_tail = b""
                    self._frame(at, item)
            return len(data)

    def read(self, size: int = -1) -> bytes:
        """Take up to ``size`` bytes (all if negative) of answers from the return pair."""
        with self._lock:
            count = len(self._answers) if size < 0 else min(size, len(self._answers))
            out = bytes(self._answers[:count])
            del self._answers[:count]
            return out

    @property
    def in_waiting(self) -> int:
        with self._lock:
            return len(self._answers)

    def reset_input_buffer(self) -> None:
        """Drop answers not yet read."""
        with self._lock:
            self._answers.clear()

    def wait_readable(
        self, timeout: float | None, give_up: Callable[[], bool] = lambda: False
    ) -> bool:
        """Block until answers are waiting, ``timeout`` passes, or ``give_up()`` is
        true when :meth:`wake` is called; True if answers are waiting."""
        with self._readable:
            # The predicate is checked under the lock, so a wake between the
            # caller's last look and this wait is not lost.
            self._readable.wait_for(lambda: bool(self._answers) or give_up(), timeout)
            return bool(self._answers)

    def wake(self) -> None:
        """Release every thread blocked in :meth:`wait_readable`."""
        with self._readable:
            self._readable.notify_all()

    # -- inside ----------------------------------------------------------------

    def _emit(self, event: TraceEvent) -> None:
        if self.trace is not None:
            self.trace(event)

    def _garbage(self, at: float, item: Garbage, how: str) -> None:
        self._garbage_bytes += len(item.data)
        self._bad_checksums += self._count_bad_checksums(item.data)
        text = f"{how} {len(item.data)} byte(s): {item.hex()}"
        self._emit(TraceEvent(at, "garbage", text, data=item.data))

    def _count_bad_checksums(self, data: bytes) -> int:
        # A bad frame can be split over two garbage runs when a byte inside it is
        # 0xB0 and the reader waited for more input, so keep the last 7 bytes.
        run = self._garbage_tail + data
        count = 0
        for i in range(len(run) - FRAME_LEN + 1):
            if run[i] == STX and run[i + 6] == ETX and run[i + 7] != xor_checksum(run[i : i + 7]):
                count += 1
        self._garbage_tail = run[-(FRAME_LEN - 1) :]
        return count

    def _frame(self, at: float, frame: Frame) -> None:
        self._frames += 1
        try:
            command = decode(frame)
        except FrameError as err:
            self._unlawful += 1
            self._received.append(Reception(at, frame.address, None, frame, False, str(err)))
            self._emit(TraceEvent(at, "unlawful", f"unlawful frame: {err}", frame.address, frame))
            return
        receiver = self._receivers.get(frame.address)
        if receiver is None:
            self._unaddressed += 1
            self._received.append(Reception(at, frame.address, command, frame, delivered=False))
            text = "no receiver at this address"
            self._emit(TraceEvent(at, "unaddressed", text, frame.address, frame, command))
            return
        self._delivered += 1
        self._received.append(Reception(at, frame.address, command, frame))
        effect = receiver.handle(command, at)
        if effect.ignored:
            self._ignored += 1
        if effect.report is None:
            kind = "ignored" if effect.ignored else "command"
            self._emit(TraceEvent(at, kind, effect.text, frame.address, frame, command))
            return
        answer = effect.report.to_bytes()
        self._reports += 1
        self._answers.extend(answer)
        self._readable.notify_all()
        self._emit(TraceEvent(at, "report", effect.text, frame.address, frame, command, answer))


_REGISTRY: dict[str, SimLine] = {}
_REGISTRY_LOCK = threading.Lock()


def get_line(name: str) -> SimLine:
    """The named line; TransportError if no line of that name exists."""
    with _REGISTRY_LOCK:
        line = _REGISTRY.get(name)
    if line is None:
        raise TransportError(f"no simulated line named {name!r} in this process")
    return line


def reset_lines() -> None:
    """Forget every named line (for tests)."""
    with _REGISTRY_LOCK:
        _REGISTRY.clear()
