"""The 8-byte BBV frame: a value with its checksum.

::

    offset  0     1          2    3    4    5    6     7
           +-----+----------+----+----+----+----+-----+----------+
           | STX | address  | b3 | b4 | b5 | b6 | ETX | checksum |
           | B0  | 0..95    |    |    |    |    | BF  | XOR 0..6 |
           +-----+----------+----+----+----+----+-----+----------+

The spec numbers bytes from 1, so offset 2 is "byte 3"; the fields keep the spec's
names (``b3``..``b6``). The wire address is the person's address minus one: camera 1
is 0x00, camera 96 is 0x5F. Only this module knows that. STX ^ ETX = 0x0F, so the
checksum is ``0x0F ^ addr ^ b3 ^ b4 ^ b5 ^ b6`` and may itself be 0xB0 or 0xBF.
That takes a payload byte with bit 7 set: every named command keeps bytes 2-6 below
0x80, so its checksum is below 0x80 too, but an unnamed additional command (say
``B0 00 00 BF 00 00 BF B0``) is lawful framing and readers must cope with it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import reduce
from operator import xor

from scheduler.errors import FrameError, RangeError

STX = 0xB0
ETX = 0xBF
FRAME_LEN = 8
ADDRESS_MIN = 1
ADDRESS_MAX = 96


def xor_checksum(data: bytes) -> int:
    """XOR of every byte of ``data``."""
    return reduce(xor, data, 0)


def check_address(address: int) -> int:
    """Return ``address`` if it is a person's address 1-96, else raise RangeError."""
    if not isinstance(address, int) or isinstance(address, bool):
        raise RangeError("address", address, ADDRESS_MIN, ADDRESS_MAX)
    if not ADDRESS_MIN <= address <= ADDRESS_MAX:
        raise RangeError("address", address, ADDRESS_MIN, ADDRESS_MAX)
    return address


def check_byte(field: str, value: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= 0xFF:
        raise RangeError(field, value, 0, 0xFF)
    return value


@dataclass(frozen=True, slots=True)
class Frame:
    """One 8-byte frame. ``address`` is 1-96; ``b3``..``b6`` are the payload bytes."""

    address: int
    b3: int
    b4: int
    b5: int
    b6: int

    def __post_init__(self) -> None:
        check_address(self.address)
        for name in ("b3", "b4", "b5", "b6"):
            check_byte(name, getattr(self, name))

    @property
    def payload(self) -> tuple[int, int, int, int]:
        return (self.b3, self.b4, self.b5, self.b6)

    @property
    def checksum(self) -> int:
        return xor_checksum(self._head())

    def _head(self) -> bytes:
        return bytes((STX, self.address - 1, self.b3, self.b4, self.b5, self.b6, ETX))

    def to_bytes(self) -> bytes:
        head = self._head()
        return head + bytes((xor_checksum(head),))

    def hex(self) -> str:
        """The frame as spaced upper-case hex, e.g. ``B0 00 00 07 00 03 BF 0B``."""
        return " ".join(f"{b:02X}" for b in self.to_bytes())

    @classmethod
    def from_bytes(cls, data: bytes) -> Frame:
        """Parse exactly 8 bytes; raise FrameError saying what is wrong."""
        if len(data) != FRAME_LEN:
            raise FrameError(f"a frame is {FRAME_LEN} bytes, got {len(data)}")
        if data[0] != STX:
            raise FrameError(f"byte 1 must be STX 0xB0, got 0x{data[0]:02X}")
        if data[6] != ETX:
            raise FrameError(f"byte 7 must be ETX 0xBF, got 0x{data[6]:02X}")
        expected = xor_checksum(data[:7])
        if data[7] != expected:
            raise FrameError(f"checksum is 0x{data[7]:02X}, expected 0x{expected:02X}")
        if data[1] > ADDRESS_MAX - 1:
            raise FrameError(f"address byte 0x{data[1]:02X} is above 0x5F (address 96)")
        return cls(data[1] + 1, data[2], data[3], data[4], data[5])
