"""Readers that hunt frames in a byte stream.

Bytes arrive in arbitrary chunks (a serial read returns what it has). A reader keeps
a partial frame across calls, passes over garbage, and resynchronises. The checksum
byte can itself be 0xB0 or 0xBF, so a STX alone proves nothing: a candidate is
trusted only when the whole of it checks (STX, ETX in place, checksum, address), and
on failure the reader slides one byte and hunts again. What it passes over comes out
as :class:`Garbage`, in order with the frames.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from scheduler.errors import FrameError
from scheduler.protocol.frame import ADDRESS_MAX, ETX, FRAME_LEN, STX, Frame
from scheduler.protocol.position import REPORT_LEN, PositionReport

T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class Garbage:
    """Bytes the reader passed over because they were no lawful frame."""

    data: bytes

    def hex(self) -> str:
        return " ".join(f"{b:02X}" for b in self.data)


class _Hunter(Generic[T]):
    def __init__(self, length: int, parse: Callable[[bytes], T]) -> None:
        self._length = length
        self._parse = parse
        self._buf = bytearray()
        self._junk = bytearray()
        self.frames = 0
        self.skipped = 0

    def feed(self, data: bytes) -> list[T | Garbage]:
        """Take the next chunk; return frames and garbage found so far, in order."""
        self._buf.extend(data)
        out: list[T | Garbage] = []
        while self._buf:
            start = self._buf.find(STX)
            if start < 0:
                self._skip(len(self._buf))
                break
            if start:
                self._skip(start)
            if len(self._buf) < self._length:
                break
            try:
                item = self._parse(bytes(self._buf[: self._length]))
            except FrameError:
                self._skip(1)
                continue
            self._emit_junk(out)
            del self._buf[: self._length]
            self.frames += 1
            out.append(item)
        # Junk always precedes what is still pending, so reporting it now keeps order.
        self._emit_junk(out)
        return out

    def flush(self) -> list[T | Garbage]:
        """End of input: whatever is held is garbage."""
        self._skip(len(self._buf))
        out: list[T | Garbage] = []
        self._emit_junk(out)
        return out

    @property
    def pending(self) -> int:
        """Bytes held for a frame that may still complete."""
        return len(self._buf)

    def _skip(self, count: int) -> None:
        self._junk.extend(self._buf[:count])
        del self._buf[:count]
        self.skipped += count

    def _emit_junk(self, out: list[T | Garbage]) -> None:
        if self._junk:
            out.append(Garbage(bytes(self._junk)))
            self._junk.clear()


class FrameReader(_Hunter[Frame]):
    """Hunts 8-byte command frames."""

    def __init__(self) -> None:
        super().__init__(FRAME_LEN, Frame.from_bytes)


class PositionReader(_Hunter[PositionReport]):
    """Hunts 12-byte REPORT POSITION answers on the return pair."""

    def __init__(self) -> None:
        super().__init__(REPORT_LEN, PositionReport.from_bytes)


class WireReader(_Hunter[Frame | PositionReport]):
    """Hunts both: 8-byte command frames and 12-byte REPORT POSITION answers, for bytes
    that may come from either pair (hex pasted into ``bbv decode``).

    The two cannot be mistaken for each other: a frame has ETX at offset 6, where an
    answer has a high byte (0-7), and an answer has bit 7 clear at offsets 2-9. A
    candidate that fails as a frame is held for an answer only while its bytes so far
    could begin one (no STX can sit inside such a prefix), else the reader slides on.
    ``frames`` counts the frames, ``reports`` the answers.
    """

    def __init__(self) -> None:
        super().__init__(REPORT_LEN, PositionReport.from_bytes)
        self.reports = 0

    def feed(self, data: bytes) -> list[Frame | PositionReport | Garbage]:
        self._buf.extend(data)
        out: list[Frame | PositionReport | Garbage] = []
        while self._buf:
            start = self._buf.find(STX)
            if start < 0:
                self._skip(len(self._buf))
                break
            if start:
                self._skip(start)
            if len(self._buf) < FRAME_LEN:
                break
            item: Frame | PositionReport
            try:
                item = Frame.from_bytes(bytes(self._buf[:FRAME_LEN]))
            except FrameError:
                if not _may_be_report(self._buf):
                    self._skip(1)
                    continue
                if len(self._buf) < REPORT_LEN:
                    break
                try:
                    item = PositionReport.from_bytes(bytes(self._buf[:REPORT_LEN]))
                except FrameError:
                    self._skip(1)
                    continue
            self._emit_junk(out)
            if isinstance(item, Frame):
                del self._buf[:FRAME_LEN]
                self.frames += 1
            else:
                del self._buf[:REPORT_LEN]
                self.reports += 1
            out.append(item)
        self._emit_junk(out)
        return out


def _may_be_report(buf: bytearray) -> bool:
    """Whether the bytes so far (STX first) could begin a 12-byte position answer."""
    head = buf[:REPORT_LEN]
    if len(head) > 1 and head[1] > ADDRESS_MAX - 1:
        return False
    for i in range(2, min(len(head), 10)):
        # Low bytes hold 7 value bits, high bytes 3 (offsets 2, 4, 6, 8).
        if head[i] & (0xF8 if i % 2 == 0 else 0x80):
            return False
    return len(head) <= 10 or head[10] == ETX


def explain(data: bytes) -> str | None:
    """Why skipped bytes that start like a frame (with STX) are none, for people: the
    first check the candidate fails, a frame cut short, or a REPORT POSITION answer
    (which travels on the return pair). None for bytes that do not start with STX."""
    if not data or data[0] != STX:
        return None
    if len(data) == REPORT_LEN:
        try:
            report = PositionReport.from_bytes(data)
        except FrameError as err:
            if _may_be_report(bytearray(data)):
                return f"a REPORT POSITION answer, but {err}"
        else:
            return (
                f"a REPORT POSITION answer from address {report.address}: pan {report.pan} "
                f"tilt {report.tilt} zoom {report.zoom} focus {report.focus}"
            )
    if len(data) < FRAME_LEN:
        return f"a frame cut short: {len(data)} of {FRAME_LEN} bytes"
    try:
        Frame.from_bytes(data[:FRAME_LEN])
    except FrameError as err:
        return str(err)
    return None
