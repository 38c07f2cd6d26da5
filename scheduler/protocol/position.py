"""The 12-byte REPORT POSITION answer (proposed by the spec, not yet in receivers).

::

    0     1        2      3      4       5       6       7       8       9       10   11
    B0  address  PAN_H  PAN_L  TILT_H  TILT_L  ZOOM_H  ZOOM_L  FOC_H   FOC_L   BF   XOR 0..10

Each value is 0-1023 in two bytes with bit 7 clear: HIGH bits 0-2 are value bits 7-9,
LOW bits 0-6 are value bits 0-6. The address byte is address - 1, as in frames.
"""

from __future__ import annotations

from dataclasses import dataclass

from scheduler.errors import FrameError, RangeError
from scheduler.protocol.frame import ADDRESS_MAX, ETX, STX, check_address, xor_checksum

REPORT_LEN = 12
VALUE_MAX = 1023
_FIELDS = ("pan", "tilt", "zoom", "focus")


def split10(value: int) -> tuple[int, int]:
    """A 10-bit value as (high, low) bytes."""
    return (value >> 7) & 0x07, value & 0x7F


def join10(high: int, low: int) -> int:
    return ((high & 0x07) << 7) | (low & 0x7F)


@dataclass(frozen=True, slots=True)
class PositionReport:
    """Where a head and lens are, each axis 0-1023 between its limit stops."""

    address: int
    pan: int
    tilt: int
    zoom: int
    focus: int

    def __post_init__(self) -> None:
        check_address(self.address)
        for name in _FIELDS:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= VALUE_MAX:
                raise RangeError(name, value, 0, VALUE_MAX)

    def to_bytes(self) -> bytes:
        body = bytearray((STX, self.address - 1))
        for name in _FIELDS:
            body.extend(split10(getattr(self, name)))
        body.append(ETX)
        return bytes(body) + bytes((xor_checksum(bytes(body)),))

    @classmethod
    def from_bytes(cls, data: bytes) -> PositionReport:
        if len(data) != REPORT_LEN:
            raise FrameError(f"a position report is {REPORT_LEN} bytes, got {len(data)}")
        if data[0] != STX:
            raise FrameError(f"position report byte 1 must be STX 0xB0, got 0x{data[0]:02X}")
        if data[10] != ETX:
            raise FrameError(f"position report byte 11 must be ETX 0xBF, got 0x{data[10]:02X}")
        expected = xor_checksum(data[:11])
        if data[11] != expected:
            raise FrameError(f"checksum is 0x{data[11]:02X}, expected 0x{expected:02X}")
        if data[1] > ADDRESS_MAX - 1:
            raise FrameError(f"address byte 0x{data[1]:02X} is above 0x5F (address 96)")
        values = data[2:10]
        if any(b & 0x80 for b in values) or any(values[i] & 0x78 for i in range(0, 8, 2)):
            raise FrameError("position bytes must have bit 7 clear (high bytes: bits 3-7 clear)")
        pan, tilt, zoom, focus = (join10(values[i], values[i + 1]) for i in range(0, 8, 2))
        return cls(data[1] + 1, pan, tilt, zoom, focus)
