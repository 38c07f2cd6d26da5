"""What the codec refuses: values outside the spec's ranges, and unlawful bytes."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from scheduler.errors import BbvError, FrameError, ProtocolError, RangeError, SpecGapError
from scheduler.protocol import (
    AuxOff,
    AuxOn,
    ErasePreset,
    Frame,
    GotoPreset,
    Move,
    Pan,
    PositionReport,
    RunPatrol,
    SavePreset,
    Stop,
    Tilt,
    Tx1500Key,
    UnknownAdditional,
    ZoomLensSpeed,
    decode,
    encode,
    parse_command,
)

# (build, field, lo, hi, reason)
RANGE_REFUSALS: list[tuple[Callable[[], object], str, int, int, str]] = [
    (lambda: encode(0, Stop()), "address", 1, 96, "address 0: people count from 1"),
    (lambda: encode(97, Stop()), "address", 1, 96, "address 97: one past the last"),
    (lambda: encode(-1, Stop()), "address", 1, 96, "negative address"),
    (lambda: Frame(97, 0, 0, 0, 0), "address", 1, 96, "a raw frame checks the address too"),
    (lambda: Frame(1, 0x100, 0, 0, 0), "b3", 0, 255, "a payload byte must fit a byte"),
    (lambda: Frame(1, 0, 0, 0, -1), "b6", 0, 255, "a payload byte cannot be negative"),
    (lambda: GotoPreset(0), "preset", 1, 32, "preset 0 is below the range"),
    (lambda: GotoPreset(33), "preset", 1, 32, "goto 33 is TX1500 2#, not a preset"),
    (lambda: GotoPreset(94), "preset", 1, 32, "goto 94 is TX1500 3#"),
    (lambda: GotoPreset(95), "preset", 1, 32, "95 belongs to the menu"),
    (lambda: GotoPreset(96), "preset", 1, 32, "96: unnamed and out of range"),
    (lambda: GotoPreset(97), "preset", 1, 32, "goto 97 is patrol 1"),
    (lambda: GotoPreset(98), "preset", 1, 32, "goto 98 is patrol 2"),
    (lambda: GotoPreset(99), "preset", 1, 32, "goto 99 is autopan"),
    (lambda: GotoPreset(100), "preset", 1, 32, "100 is above every table row"),
    (lambda: SavePreset(0), "preset", 1, 32, "save 0"),
    (lambda: SavePreset(33), "preset", 1, 32, "save 33"),
    (lambda: SavePreset(95), "preset", 1, 32, "save 95 is display menu"),
    (lambda: SavePreset(99), "preset", 1, 32, "save 99 is report position"),
    (lambda: SavePreset(100), "preset", 1, 32, "save 100"),
    (lambda: ErasePreset(0), "preset", 1, 32, "erase 0"),
    (lambda: ErasePreset(94), "preset", 1, 32, "erase 94"),
    (lambda: ErasePreset(97), "preset", 1, 32, "erase 97"),
    (lambda: ErasePreset(98), "preset", 1, 32, "erase 98"),
    (lambda: ErasePreset(100), "preset", 1, 32, "erase 100"),
    (lambda: GotoPreset(True), "preset", 1, 32, "a bool is not a preset number"),
    (lambda: AuxOn(0), "aux", 1, 8, "aux 0 on"),
    (lambda: AuxOn(9), "aux", 1, 8, "aux 9 on"),
    (lambda: AuxOff(0), "aux", 1, 8, "aux 0 off"),
    (lambda: AuxOff(9), "aux", 1, 8, "aux 9 off"),
    (lambda: ZoomLensSpeed(4), "zoom lens speed", 0, 3, "zoom lens speed 4"),
    (lambda: ZoomLensSpeed(-1), "zoom lens speed", 0, 3, "negative zoom lens speed"),
    (lambda: Move(pan=Pan.LEFT, pan_speed=0x41), "pan speed", 0, 0x40, "pan speed 0x41"),
    (lambda: Move(pan=Pan.LEFT, pan_speed=-1), "pan speed", 0, 0x40, "negative pan speed"),
    (lambda: Move(tilt=Tilt.UP, tilt_speed=0x40), "tilt speed", 0, 0x3F, "tilt 0x40 is pan's max"),
    (lambda: RunPatrol(0), "patrol", 1, 2, "patrol 0"),
    (lambda: RunPatrol(3), "patrol", 1, 2, "patrol 3: receivers have two"),
    (lambda: Tx1500Key(0), "tx1500 key", 2, 4, "no 0# key"),
    (lambda: Tx1500Key(5), "tx1500 key", 2, 4, "5# has no row"),
    (lambda: PositionReport(1, 1024, 0, 0, 0), "pan", 0, 1023, "pan 1024 needs 11 bits"),
    (lambda: PositionReport(1, 0, -1, 0, 0), "tilt", 0, 1023, "negative tilt"),
    (lambda: PositionReport(1, 0, 0, 1024, 0), "zoom", 0, 1023, "zoom 1024"),
    (lambda: PositionReport(1, 0, 0, 0, 1024), "focus", 0, 1023, "focus 1024"),
    (lambda: PositionReport(0, 0, 0, 0, 0), "address", 1, 96, "report from address 0"),
    (lambda: parse_command(["goto", "33"]), "preset", 1, 32, "the words go through the same check"),
    (lambda: parse_command(["aux", "9", "on"]), "aux", 1, 8, "aux 9 typed"),
    (
        lambda: parse_command(["move", "left", "speed=0x41"]),
        "pan speed",
        0,
        0x40,
        "speed= sets pan",
    ),
    (lambda: parse_command(["patrol", "3"]), "patrol", 1, 2, "patrol 3 typed"),
    (lambda: parse_command(["zoom-speed", "4"]), "zoom lens speed", 0, 3, "zoom-speed 4 typed"),
]


@pytest.mark.parametrize(
    ("build", "field", "lo", "hi", "reason"), RANGE_REFUSALS, ids=[r[-1] for r in RANGE_REFUSALS]
)
def test_out_of_range_values_are_refused_naming_field_and_range(
    build: Callable[[], object], field: str, lo: int, hi: int, reason: str
) -> None:
    with pytest.raises(RangeError) as info:
        build()
    err = info.value
    assert (err.field, err.lo, err.hi) == (field, lo, hi), reason
    assert str(err).startswith(f"{field} must be {lo}-{hi}, got "), reason
    assert isinstance(err, BbvError)


SPECIAL_NOTES = [
    (lambda: GotoPreset(33), "tx1500 2"),
    (lambda: GotoPreset(94), "tx1500 3"),
    (lambda: SavePreset(95), "menu"),
    (lambda: GotoPreset(97), "patrol 1"),
    (lambda: GotoPreset(98), "patrol 2"),
    (lambda: GotoPreset(99), "autopan"),
    (lambda: SavePreset(99), "report-position"),
]


@pytest.mark.parametrize(("build", "command"), SPECIAL_NOTES, ids=[c for _, c in SPECIAL_NOTES])
def test_special_presets_point_to_their_named_command(
    build: Callable[[], object], command: str
) -> None:
    with pytest.raises(RangeError, match="reserved by the spec") as info:
        build()
    assert command in str(info.value)


@pytest.mark.parametrize("build", [lambda: Tx1500Key(1), lambda: parse_command(["tx1500", "1#"])])
def test_tx1500_1_has_no_bytes_in_the_spec(build: Callable[[], object]) -> None:
    with pytest.raises(SpecGapError) as info:
        build()
    message = str(info.value)
    assert "no bytes" in message
    assert "tx1500 key" in message
    assert "2-4" in message


OTHER_REFUSALS: list[tuple[Callable[[], object], str, str]] = [
    (Move, "at least one direction", "a move with no axis is no move"),
    (
        lambda: Move(pan=Tilt.UP),  # type: ignore[arg-type]
        "pan must be Pan.LEFT, Pan.RIGHT or None",
        "axis of the wrong kind",
    ),
    (lambda: UnknownAdditional(0, 0x07, 0, 0x03), "named command (goto)", "goto 3 has a name"),
    (lambda: UnknownAdditional(0, 0x04, 0, 0), "bit 0 set", "bit 0 clear is manual"),
    (lambda: UnknownAdditional(0, 0x101, 0, 0), "b4 must be 0-255", "a byte must fit a byte"),
]


@pytest.mark.parametrize(
    ("build", "needle", "reason"), OTHER_REFUSALS, ids=[r for _, _, r in OTHER_REFUSALS]
)
def test_unlawful_values_are_refused_with_a_reason(
    build: Callable[[], object], needle: str, reason: str
) -> None:
    with pytest.raises(ProtocolError) as info:
        build()
    assert needle in str(info.value), reason


# Bytes that are no frame at all: Frame.from_bytes refuses them.
BAD_FRAMES: list[tuple[str, str, str]] = [
    ("A0 00 00 07 00 03 BF 1B", "byte 1 must be STX 0xB0, got 0xA0", "wrong STX"),
    ("B0 00 00 07 00 03 BE 0A", "byte 7 must be ETX 0xBF, got 0xBE", "wrong ETX"),
    ("B0 00 00 07 00 03 BF 0C", "checksum is 0x0C, expected 0x0B", "checksum off by one"),
    ("B0 00 00 07 00 03 BF B0", "checksum is 0xB0, expected 0x0B", "an STX where the sum goes"),
    ("B0 60 00 07 00 03 BF 6B", "address byte 0x60 is above 0x5F", "address 97 on the wire"),
    ("B0 FF 00 07 00 03 BF F4", "address byte 0xFF is above 0x5F", "address byte all ones"),
    ("B0 00 00 07 00 03 BF", "a frame is 8 bytes, got 7", "one byte short"),
    ("B0 00 00 07 00 03 BF 0B 00", "a frame is 8 bytes, got 9", "one byte long"),
]


@pytest.mark.parametrize(("data", "message", "reason"), BAD_FRAMES, ids=[r[-1] for r in BAD_FRAMES])
def test_bad_framing_is_a_frame_error(data: str, message: str, reason: str) -> None:
    with pytest.raises(FrameError) as info:
        Frame.from_bytes(bytes.fromhex(data))
    assert message in str(info.value), reason


# Lawful framing, unlawful manual payload: decode refuses them.
UNLAWFUL_MANUAL: list[tuple[str, str, str]] = [
    ("B0 00 80 00 00 00 BF 8F", "byte 3 bit 7 must be 0", "byte 3 bit 7 is always 0"),
    ("B0 00 00 84 00 00 BF 8B", "byte 4 bit 7 must be 0", "byte 4 bit 7 is always 0"),
    ("B0 00 10 00 00 00 BF 1F", "byte 3 bits 4-6", "reserved bit 4"),
    ("B0 00 20 00 00 00 BF 2F", "byte 3 bits 4-6", "reserved bit 5"),
    ("B0 00 40 00 00 00 BF 4F", "byte 3 bits 4-6", "reserved bit 6"),
    ("B0 00 00 06 20 20 BF 09", "pan left and pan right are both set", "pan both ways"),
    ("B0 00 00 18 20 20 BF 17", "tilt up and tilt down are both set", "tilt both ways"),
    ("B0 00 00 60 20 20 BF 6F", "zoom in and zoom out are both set", "zoom both ways"),
    ("B0 00 03 00 20 20 BF 0C", "focus near and focus far are both set", "focus both ways"),
    ("B0 00 0C 00 20 20 BF 03", "iris open and iris close are both set", "iris both ways"),
    ("B0 00 00 04 41 00 BF 4A", "pan speed (byte 5) must be 0x00-0x40, got 0x41", "pan 0x41"),
    ("B0 00 00 08 00 40 BF 47", "tilt speed (byte 6) must be 0x00-0x3F, got 0x40", "tilt 0x40"),
    ("B0 00 00 00 41 00 BF 4E", "pan speed (byte 5)", "a stop's speed bytes keep their range"),
    ("B0 00 00 00 00 FF BF F0", "tilt speed (byte 6)", "a stop with tilt speed 0xFF"),
]


@pytest.mark.parametrize(
    ("data", "message", "reason"), UNLAWFUL_MANUAL, ids=[r[-1] for r in UNLAWFUL_MANUAL]
)
def test_unlawful_manual_frames_are_refused_by_decode(data: str, message: str, reason: str) -> None:
    frame = Frame.from_bytes(bytes.fromhex(data))
    with pytest.raises(FrameError) as info:
        decode(frame)
    assert message in str(info.value), reason


# (words, message, why): raw bytes that would act on a special preset.
BACK_DOORS = [
    (
        "unknown 00 03 00 21",
        "would save preset 33, which is reserved by the spec for tx1500 2",
        "save 33",
    ),
    (
        "unknown 00 07 00 5F",
        "would go to preset 95, which is reserved by the spec for menu",
        "goto 95",
    ),
    (
        "unknown 00 05 00 63",
        "would erase preset 99, which is reserved by the spec for autopan",
        "erase 99",
    ),
    ("unknown 0x00 0x03 0x00 0x5E", "would save preset 94", "0x spelling"),
]


@pytest.mark.parametrize(("words", "message", "why"), BACK_DOORS)
def test_unknown_bytes_do_not_reach_special_presets(words: str, message: str, why: str) -> None:
    with pytest.raises(ProtocolError, match=message):
        parse_command(words.split())


def test_unknown_bytes_may_reach_presets_the_spec_does_not_reserve() -> None:
    # Preset 34 has no meaning in the spec: a lawful unnamed additional command.
    assert parse_command(["unknown", "00", "07", "00", "22"]) == UnknownAdditional(0, 0x07, 0, 0x22)
