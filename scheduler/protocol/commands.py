"""One typed command per row of the BBV spec, and the codec between commands and frames.

Byte 4 bit 0 selects the command type. Manual movement (bit 0 = 0)::

    byte 3: bit 7 always 0 | bits 6-4 future expansion | 3 IRIS CLOSE | 2 IRIS OPEN
                           | 1 FOCUS FAR | 0 FOCUS NEAR
    byte 4: bit 7 always 0 | 6 ZOOM OUT | 5 ZOOM IN | 4 TILT DOWN | 3 TILT UP
                           | 2 PAN LEFT | 1 PAN RIGHT | 0 = 0
    byte 5: pan speed 0x00-0x40      byte 6: tilt speed 0x00-0x3F

A manual frame with every movement bit clear is the stop; it decodes as such whatever
its (in-range) speed bytes, and encodes with them zero. Additional commands
(bit 0 = 1) are the table rows: byte 3 = byte 5 = 0x00, byte 4 the opcode, byte 6 the
argument. Presets 33, 94, 95, 97, 98 and 99 carry named functions (TX1500 keys, menu,
patrols, autopan, report position): they are reachable only through those commands,
never as a user preset. TX1500 1# has no bytes in the spec and is refused.

Focus follows the spec (bit 0 = NEAR, bit 1 = FAR); some Pelco-P-derived decoders read
those two bits the other way round.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import ClassVar, TypeVar

from scheduler.errors import FrameError, ProtocolError, RangeError, SpecGapError
from scheduler.protocol.frame import Frame

PAN_SPEED_MAX = 0x40
TILT_SPEED_MAX = 0x3F
DEFAULT_SPEED = 0x20
PRESET_MIN, PRESET_MAX = 1, 32
AUX_MIN, AUX_MAX = 1, 8
ZOOM_SPEED_MAX = 3

OP_SAVE = 0x03
OP_ERASE = 0x05
OP_GOTO = 0x07
OP_AUX_ON = 0x09
OP_AUX_OFF = 0x0B
OP_TX1500_4 = 0x0F
OP_ZOOM_SPEED = 0x25

# Preset numbers the spec gives to named functions, and the command that owns each.
SPECIAL_PRESETS: dict[int, str] = {
    33: "tx1500 2 (go to preset 33)",
    94: "tx1500 3 (go to preset 94)",
    95: "menu (save preset 95)",
    97: "patrol 1 (go to preset 97)",
    98: "patrol 2 (go to preset 98)",
    99: "autopan (go to preset 99) / report-position (save preset 99)",
}

_B3_FOCUS_NEAR, _B3_FOCUS_FAR, _B3_IRIS_OPEN, _B3_IRIS_CLOSE = 0x01, 0x02, 0x04, 0x08
_B3_RESERVED = 0x70
_B3_ALWAYS_ZERO = 0x80
_B4_PAN_RIGHT, _B4_PAN_LEFT, _B4_TILT_UP, _B4_TILT_DOWN = 0x02, 0x04, 0x08, 0x10
_B4_ZOOM_IN, _B4_ZOOM_OUT = 0x20, 0x40
_B4_ALWAYS_ZERO = 0x80
_B4_ADDITIONAL = 0x01

_E = TypeVar("_E", bound=enum.Enum)


class Pan(enum.Enum):
    LEFT = _B4_PAN_LEFT
    RIGHT = _B4_PAN_RIGHT


class Tilt(enum.Enum):
    UP = _B4_TILT_UP
    DOWN = _B4_TILT_DOWN


class Zoom(enum.Enum):
    IN = _B4_ZOOM_IN
    OUT = _B4_ZOOM_OUT


class Focus(enum.Enum):
    NEAR = _B3_FOCUS_NEAR
    FAR = _B3_FOCUS_FAR


class Iris(enum.Enum):
    OPEN = _B3_IRIS_OPEN
    CLOSE = _B3_IRIS_CLOSE


_AXES: tuple[tuple[str, type[enum.Enum]], ...] = (
    ("pan", Pan),
    ("tilt", Tilt),
    ("zoom", Zoom),
    ("focus", Focus),
    ("iris", Iris),
)


class Aux(enum.IntEnum):
    """The named auxiliary outputs (24June04 revision: lights 1, wiper 2, wash 3)."""

    LIGHTS = 1
    WIPER = 2
    WASH = 3


_AUX_NOTE = "1 lights, 2 wiper, 3 wash, 4-8 as wired"


def _check_int(field: str, value: object, lo: int, hi: int, note: str = "") -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
        raise RangeError(field, value, lo, hi, note)
    return value


def _check_user_preset(value: object) -> int:
    if isinstance(value, int) and not isinstance(value, bool) and value in SPECIAL_PRESETS:
        raise RangeError(
            "preset",
            value,
            PRESET_MIN,
            PRESET_MAX,
            # Not "use X": for save 33 or erase 99 there is no command to point to.
            f"{value} is reserved by the spec for {SPECIAL_PRESETS[value]}",
        )
    return _check_int("preset", value, PRESET_MIN, PRESET_MAX)


class Command:
    """Base of every typed command: a frozen value that knows its four payload bytes."""

    __slots__ = ()
    kind: ClassVar[str]
    #: True for commands that start motion the receiver keeps up until told otherwise.
    latches_motion: ClassVar[bool] = False
    #: What the spec says about this command beyond its bytes, for people to read.
    spec_note: ClassVar[str | None] = None

    def payload(self) -> tuple[int, int, int, int]:
        raise NotImplementedError


@dataclass(frozen=True, slots=True)
class Move(Command):
    """Manual movement: any lawful combination of axes, latched until a Stop."""

    kind: ClassVar[str] = "move"
    latches_motion: ClassVar[bool] = True

    pan: Pan | None = None
    tilt: Tilt | None = None
    zoom: Zoom | None = None
    focus: Focus | None = None
    iris: Iris | None = None
    pan_speed: int = DEFAULT_SPEED
    tilt_speed: int = DEFAULT_SPEED

    def __post_init__(self) -> None:
        for name, axis in _AXES:
            value = getattr(self, name)
            if value is not None and not isinstance(value, axis):
                choices = ", ".join(f"{axis.__name__}.{m.name}" for m in axis)
                raise ProtocolError(f"{name} must be {choices} or None, got {value!r}")
        _check_int("pan speed", self.pan_speed, 0, PAN_SPEED_MAX, "0x00-0x40")
        _check_int("tilt speed", self.tilt_speed, 0, TILT_SPEED_MAX, "0x00-0x3F")
        if not any((self.pan, self.tilt, self.zoom, self.focus, self.iris)):
            raise ProtocolError(
                "move needs at least one direction (pan, tilt, zoom, focus or iris); "
                "with none it is a stop"
            )

    def payload(self) -> tuple[int, int, int, int]:
        b3 = (self.focus.value if self.focus else 0) | (self.iris.value if self.iris else 0)
        b4 = (
            (self.pan.value if self.pan else 0)
            | (self.tilt.value if self.tilt else 0)
            | (self.zoom.value if self.zoom else 0)
        )
        return (b3, b4, self.pan_speed, self.tilt_speed)


@dataclass(frozen=True, slots=True)
class Stop(Command):
    """The all-zero manual frame: every movement bit clear."""

    kind: ClassVar[str] = "stop"

    def payload(self) -> tuple[int, int, int, int]:
        return (0, 0, 0, 0)


@dataclass(frozen=True, slots=True)
class _PresetCommand(Command):
    preset: int
    opcode: ClassVar[int]

    def __post_init__(self) -> None:
        _check_user_preset(self.preset)

    def payload(self) -> tuple[int, int, int, int]:
        return (0, self.opcode, 0, self.preset)


@dataclass(frozen=True, slots=True)
class SavePreset(_PresetCommand):
    kind: ClassVar[str] = "save"
    opcode: ClassVar[int] = OP_SAVE


@dataclass(frozen=True, slots=True)
class ErasePreset(_PresetCommand):
    kind: ClassVar[str] = "erase"
    opcode: ClassVar[int] = OP_ERASE


@dataclass(frozen=True, slots=True)
class GotoPreset(_PresetCommand):
    kind: ClassVar[str] = "goto"
    opcode: ClassVar[int] = OP_GOTO


@dataclass(frozen=True, slots=True)
class AuxOn(Command):
    """Auxiliary relay ON: 1 = lights, 2 = wiper, 3 = wash, 4-8 site-wired."""

    kind: ClassVar[str] = "aux-on"
    aux: int

    def __post_init__(self) -> None:
        _check_int("aux", self.aux, AUX_MIN, AUX_MAX, _AUX_NOTE)

    def payload(self) -> tuple[int, int, int, int]:
        return (0, OP_AUX_ON, 0, int(self.aux))


@dataclass(frozen=True, slots=True)
class AuxOff(Command):
    """Auxiliary relay OFF."""

    kind: ClassVar[str] = "aux-off"
    aux: int

    def __post_init__(self) -> None:
        _check_int("aux", self.aux, AUX_MIN, AUX_MAX, _AUX_NOTE)

    def payload(self) -> tuple[int, int, int, int]:
        return (0, OP_AUX_OFF, 0, int(self.aux))


@dataclass(frozen=True, slots=True)
class ZoomLensSpeed(Command):
    kind: ClassVar[str] = "zoom-speed"
    speed: int

    def __post_init__(self) -> None:
        _check_int("zoom lens speed", self.speed, 0, ZOOM_SPEED_MAX)

    def payload(self) -> tuple[int, int, int, int]:
        return (0, OP_ZOOM_SPEED, 0, self.speed)


@dataclass(frozen=True, slots=True)
class Autopan(Command):
    """AUTOPAN (ON): go to preset 99."""

    kind: ClassVar[str] = "autopan"
    latches_motion: ClassVar[bool] = True

    def payload(self) -> tuple[int, int, int, int]:
        return (0, OP_GOTO, 0, 99)


@dataclass(frozen=True, slots=True)
class RunPatrol(Command):
    """RUN PATROL 1 / 2: go to preset 97 / 98."""

    kind: ClassVar[str] = "patrol"
    latches_motion: ClassVar[bool] = True
    patrol: int

    def __post_init__(self) -> None:
        _check_int("patrol", self.patrol, 1, 2)

    def payload(self) -> tuple[int, int, int, int]:
        return (0, OP_GOTO, 0, 96 + self.patrol)


@dataclass(frozen=True, slots=True)
class DisplayMenu(Command):
    """DISPLAY MENU: save preset 95."""

    kind: ClassVar[str] = "menu"

    def payload(self) -> tuple[int, int, int, int]:
        return (0, OP_SAVE, 0, 95)


_TX1500_PAYLOAD = {2: (0, OP_GOTO, 0, 33), 3: (0, OP_GOTO, 0, 94), 4: (0, OP_TX1500_4, 0, 0)}


@dataclass(frozen=True, slots=True)
class Tx1500Key(Command):
    """TX1500 keypad keys 2#, 3#, 4#. The spec leaves 1# without bytes: refused."""

    kind: ClassVar[str] = "tx1500"
    key: int

    def __post_init__(self) -> None:
        if self.key == 1 and not isinstance(self.key, bool):
            raise SpecGapError(
                "tx1500 key 1# has no bytes in the BBV spec (its row is blank); "
                "tx1500 key must be 2-4"
            )
        _check_int("tx1500 key", self.key, 2, 4, "1# has no bytes in the spec")

    def payload(self) -> tuple[int, int, int, int]:
        return _TX1500_PAYLOAD[self.key]


@dataclass(frozen=True, slots=True)
class ReportPosition(Command):
    """REPORT POSITION: save preset 99. The spec marks the answer as proposed."""

    kind: ClassVar[str] = "report-position"
    spec_note: ClassVar[str | None] = (
        "the spec marks REPORT POSITION as proposed and not yet supported by receivers; "
        "expect no answer"
    )

    def payload(self) -> tuple[int, int, int, int]:
        return (0, OP_SAVE, 0, 99)


@dataclass(frozen=True, slots=True)
class UnknownAdditional(Command):
    """A lawful additional-command frame (byte 4 bit 0 = 1) that the spec does not name."""

    kind: ClassVar[str] = "unknown"
    b3: int
    b4: int
    b5: int
    b6: int

    def __post_init__(self) -> None:
        for name in ("b3", "b4", "b5", "b6"):
            _check_int(name, getattr(self, name), 0, 0xFF)
        if not self.b4 & _B4_ADDITIONAL:
            raise ProtocolError(
                f"b4 must have bit 0 set in an additional command, got 0x{self.b4:02X} "
                "(bit 0 clear is a manual command: use move or stop)"
            )
        named = _decode_additional(self.b3, self.b4, self.b5, self.b6)
        if named is not None:
            raise ProtocolError(
                f"bytes {self.b3:02X} {self.b4:02X} {self.b5:02X} {self.b6:02X} are a named "
                f"command ({named.kind}), not an unknown one"
            )

    def payload(self) -> tuple[int, int, int, int]:
        return (self.b3, self.b4, self.b5, self.b6)


def encode(address: int, command: Command) -> Frame:
    """The frame that sends ``command`` to ``address`` (1-96)."""
    return Frame(address, *command.payload())


def decode(frame: Frame) -> Command:
    """The typed command a frame carries; FrameError for unlawful manual frames."""
    b3, b4, b5, b6 = frame.payload
    if b4 & _B4_ADDITIONAL:
        named = _decode_additional(b3, b4, b5, b6)
        return named if named is not None else UnknownAdditional(b3, b4, b5, b6)
    return _decode_manual(b3, b4, b5, b6)


def _decode_manual(b3: int, b4: int, b5: int, b6: int) -> Command:
    if b3 & _B3_ALWAYS_ZERO:
        raise FrameError(f"byte 3 bit 7 must be 0 in a manual command, got 0x{b3:02X}")
    if b4 & _B4_ALWAYS_ZERO:
        raise FrameError(f"byte 4 bit 7 must be 0 in a manual command, got 0x{b4:02X}")
    if b3 & _B3_RESERVED:
        raise FrameError(f"byte 3 bits 4-6 are future expansion and must be 0, got 0x{b3:02X}")
    pan = _axis(b4, Pan, "pan left and pan right")
    tilt = _axis(b4, Tilt, "tilt up and tilt down")
    zoom = _axis(b4, Zoom, "zoom in and zoom out")
    focus = _axis(b3, Focus, "focus near and focus far")
    iris = _axis(b3, Iris, "iris open and iris close")
    # The speed ranges are part of every manual frame's layout, the stop included.
    if b5 > PAN_SPEED_MAX:
        raise FrameError(f"pan speed (byte 5) must be 0x00-0x40, got 0x{b5:02X}")
    if b6 > TILT_SPEED_MAX:
        raise FrameError(f"tilt speed (byte 6) must be 0x00-0x3F, got 0x{b6:02X}")
    if not any((pan, tilt, zoom, focus, iris)):
        # Speeds mean nothing without a movement bit: any such frame is the stop.
        return Stop()
    return Move(pan, tilt, zoom, focus, iris, pan_speed=b5, tilt_speed=b6)


def _axis(byte: int, axis: type[_E], both: str) -> _E | None:
    hits = [member for member in axis if byte & member.value]
    if len(hits) > 1:
        raise FrameError(f"{both} are both set in one manual command")
    return hits[0] if hits else None


def _decode_additional(b3: int, b4: int, b5: int, b6: int) -> Command | None:
    if b3 or b5:
        return None
    user_preset = PRESET_MIN <= b6 <= PRESET_MAX
    if b4 == OP_GOTO:
        if user_preset:
            return GotoPreset(b6)
        special: dict[int, Command] = {
            33: Tx1500Key(2),
            94: Tx1500Key(3),
            97: RunPatrol(1),
            98: RunPatrol(2),
            99: Autopan(),
        }
        return special.get(b6)
    if b4 == OP_SAVE:
        if user_preset:
            return SavePreset(b6)
        return {95: DisplayMenu(), 99: ReportPosition()}.get(b6)
    if b4 == OP_ERASE and user_preset:
        return ErasePreset(b6)
    if b4 in (OP_AUX_ON, OP_AUX_OFF) and AUX_MIN <= b6 <= AUX_MAX:
        return AuxOn(b6) if b4 == OP_AUX_ON else AuxOff(b6)
    if b4 == OP_ZOOM_SPEED and b6 <= ZOOM_SPEED_MAX:
        return ZoomLensSpeed(b6)
    if b4 == OP_TX1500_4 and b6 == 0:
        return Tx1500Key(4)
    return None
