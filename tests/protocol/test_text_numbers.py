"""Numbers in the command words, and what ``speed=`` sets on each axis."""

from __future__ import annotations

import pytest

from scheduler.errors import ProtocolError, RangeError
from scheduler.protocol import (
    AuxOff,
    AuxOn,
    Command,
    ErasePreset,
    GotoPreset,
    Move,
    Pan,
    RunPatrol,
    SavePreset,
    Tilt,
    Tx1500Key,
    UnknownAdditional,
    Zoom,
    ZoomLensSpeed,
    parse_command,
)
from scheduler.protocol.text import number

# (text, value, why)
NUMBERS = [
    ("3", 3, "plain decimal"),
    ("03", 3, "a leading zero is decimal, not C's octal"),
    ("010", 10, "010 is ten, as an operator means it"),
    ("0010", 10, "several leading zeros"),
    ("00", 0, "zero written twice"),
    ("09", 9, "a digit octal would not have"),
    ("0x10", 16, "0x hex stays hex"),
    ("0X1f", 31, "upper-case X, mixed-case digits"),
    ("0x0010", 16, "hex with leading zeros"),
    ("-010", -10, "a sign, so that the range check names the value"),
]


@pytest.mark.parametrize(("text", "value", "why"), NUMBERS, ids=[r[-1] for r in NUMBERS])
def test_numbers_are_decimal_or_0x_hex(text: str, value: int, why: str) -> None:
    assert number(text, "preset") == value, why


# (text, why)
NOT_NUMBERS = [
    ("0b11", "binary is not offered"),
    ("0o7", "octal is not offered"),
    ("1_0", "no underscores"),
    ("+5", "no plus sign"),
    (" 5", "no blanks"),
    ("0x", "0x with no digits"),
    ("10h", "no suffix notation"),
    ("", "nothing"),
]


@pytest.mark.parametrize(("text", "why"), NOT_NUMBERS, ids=[r[-1] for r in NOT_NUMBERS])
def test_other_spellings_are_refused_naming_the_field(text: str, why: str) -> None:
    with pytest.raises(ProtocolError, match="preset must be a decimal or 0x-hex number") as info:
        number(text, "preset")
    assert not isinstance(info.value, RangeError), why


# Every number field of the grammar, typed with leading zeros: (words, command, why)
LEADING_ZEROS: list[tuple[str, Command, str]] = [
    ("goto 03", GotoPreset(3), "goto's preset"),
    ("save 010", SavePreset(10), "save's preset"),
    ("erase 032", ErasePreset(32), "erase's preset, the last one"),
    ("aux 01 on", AuxOn(1), "an aux output by number"),
    ("aux 08 off", AuxOff(8), "the last aux output"),
    ("zoom-speed 03", ZoomLensSpeed(3), "the zoom lens speed"),
    ("patrol 01", RunPatrol(1), "a patrol"),
    ("tx1500 02#", Tx1500Key(2), "a keypad key as printed"),
    ("tx1500 03", Tx1500Key(3), "a keypad key without the #"),
    (
        "move left pan-speed=010",
        Move(pan=Pan.LEFT, pan_speed=10, tilt_speed=0x20),
        "pan-speed=",
    ),
    ("move up tilt-speed=07", Move(tilt=Tilt.UP, tilt_speed=7), "tilt-speed="),
    ("move left up speed=010", Move(Pan.LEFT, Tilt.UP, pan_speed=10, tilt_speed=10), "speed="),
    ("unknown 00 07 00 22", UnknownAdditional(0, 0x07, 0, 0x22), "unknown's bytes stay hex"),
]


@pytest.mark.parametrize(
    ("words", "command", "why"), LEADING_ZEROS, ids=[r[-1] for r in LEADING_ZEROS]
)
def test_every_number_field_takes_leading_zeros(words: str, command: Command, why: str) -> None:
    assert parse_command(words.split()) == command, why


# speed=N sets pan and tilt speed; the spec gives pan 0x00-0x40 and tilt 0x00-0x3F.
# (words, pan speed, tilt speed, why)
SPEEDS = [
    ("move left speed=0x40", 0x40, 0x3F, "pan at its top: the still tilt byte takes tilt's top"),
    ("move right speed=64", 0x40, 0x3F, "the same in decimal"),
    ("move left speed=0x10", 0x10, 0x10, "a speed both axes have goes to both bytes"),
    ("move up speed=0x3F", 0x3F, 0x3F, "tilt at its top"),
    ("move in speed=0x40", 0x40, 0x3F, "zoom alone: neither speed byte is used, both lawful"),
    ("move speed=0x40 left", 0x40, 0x3F, "speed= may come before the direction"),
    ("move left speed=0x40 tilt-speed=0x10", 0x40, 0x10, "a later tilt-speed= wins"),
    ("move left tilt-speed=0x10 speed=0x40", 0x40, 0x3F, "a later speed= wins"),
]


@pytest.mark.parametrize(("words", "pan", "tilt", "why"), SPEEDS, ids=[r[-1] for r in SPEEDS])
def test_speed_sets_each_axis_within_its_range(words: str, pan: int, tilt: int, why: str) -> None:
    move = parse_command(words.split())
    assert isinstance(move, Move)
    assert (move.pan_speed, move.tilt_speed) == (pan, tilt), why


def test_a_pan_only_move_at_full_speed_is_the_frame_expected() -> None:
    move = parse_command(["move", "left", "speed=0x40"])
    assert move == Move(pan=Pan.LEFT, pan_speed=0x40, tilt_speed=0x3F)
    assert move.payload() == (0, 0x04, 0x40, 0x3F)


# (words, field, why)
SPEED_REFUSALS = [
    ("move left up speed=0x40", "tilt speed", "tilt moves: 0x40 is above its range"),
    ("move up speed=0x40", "tilt speed", "tilt alone at pan's top"),
    ("move left tilt-speed=0x40", "tilt speed", "typed for tilt itself: checked as typed"),
    ("move left speed=0x41", "pan speed", "above pan's range"),
    ("move in speed=0x41", "pan speed", "above both ranges: refused, not capped"),
    ("move down speed=-1", "pan speed", "negative"),
]


@pytest.mark.parametrize(
    ("words", "field", "why"), SPEED_REFUSALS, ids=[r[-1] for r in SPEED_REFUSALS]
)
def test_speeds_outside_a_moving_axis_range_are_refused(words: str, field: str, why: str) -> None:
    with pytest.raises(RangeError) as info:
        parse_command(words.split())
    assert info.value.field == field, why


def test_zoom_only_move_keeps_its_axis() -> None:
    assert parse_command(["move", "in", "speed=3"]) == Move(zoom=Zoom.IN, pan_speed=3, tilt_speed=3)
