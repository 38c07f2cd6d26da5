"""Properties of the command codec over every lawful command and address."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from scheduler.errors import FrameError, ProtocolError
from scheduler.protocol import (
    Autopan,
    AuxOff,
    AuxOn,
    Command,
    DisplayMenu,
    ErasePreset,
    Focus,
    Frame,
    GotoPreset,
    Iris,
    Move,
    Pan,
    ReportPosition,
    RunPatrol,
    SavePreset,
    Stop,
    Tilt,
    Tx1500Key,
    UnknownAdditional,
    Zoom,
    ZoomLensSpeed,
    decode,
    describe,
    encode,
    parse_command,
)
from scheduler.protocol.text import reserved_preset_verb

ADDRESSES = range(1, 97)
Directions = tuple[Pan | None, Tilt | None, Zoom | None, Focus | None, Iris | None]
# Every lawful combination of directions (3^5 - 1: all-None is the stop, not a move).
DIRECTIONS: list[Directions] = [
    combo
    for combo in itertools.product(
        [None, *Pan], [None, *Tilt], [None, *Zoom], [None, *Focus], [None, *Iris]
    )
    if any(combo)
]


def move(combo: Directions, pan_speed: int, tilt_speed: int) -> Move:
    pan, tilt, zoom, focus, iris = combo
    return Move(pan, tilt, zoom, focus, iris, pan_speed=pan_speed, tilt_speed=tilt_speed)


# Every command that is not a Move, spelled out from the spec's table.
FIXED_COMMANDS: list[Command] = [
    Stop(),
    *(cls(p) for cls in (SavePreset, ErasePreset, GotoPreset) for p in range(1, 33)),
    *(cls(a) for cls in (AuxOn, AuxOff) for a in range(1, 9)),
    *(ZoomLensSpeed(s) for s in range(4)),
    Autopan(),
    RunPatrol(1),
    RunPatrol(2),
    DisplayMenu(),
    Tx1500Key(2),
    Tx1500Key(3),
    Tx1500Key(4),
    ReportPosition(),
]

addresses = st.integers(1, 96)
moves = st.builds(
    move,
    st.sampled_from(DIRECTIONS),
    st.integers(0, 0x40),
    st.integers(0, 0x3F),
)


@st.composite
def unknowns(draw: st.DrawFn) -> UnknownAdditional:
    b3, b5, b6 = draw(st.integers(0, 255)), draw(st.integers(0, 255)), draw(st.integers(0, 255))
    b4 = draw(st.integers(0, 255)) | 0x01
    try:
        return UnknownAdditional(b3, b4, b5, b6)
    except ProtocolError:
        assume(False)
        raise


commands = st.one_of(moves, st.sampled_from(FIXED_COMMANDS), unknowns())


def test_every_fixed_command_round_trips_at_every_address() -> None:
    # Exhaustive: 125 commands x 96 addresses.
    for address, command in itertools.product(ADDRESSES, FIXED_COMMANDS):
        frame = encode(address, command)
        assert Frame.from_bytes(frame.to_bytes()) == frame
        assert decode(frame) == command, (address, command)


def test_every_direction_combination_round_trips() -> None:
    # Exhaustive over the 242 lawful combinations, with distinct speeds at both limits.
    for combo in DIRECTIONS:
        for pan_speed, tilt_speed in ((0, 0x3F), (0x40, 0)):
            command = move(combo, pan_speed, tilt_speed)
            assert decode(encode(1, command)) == command


@given(address=addresses, command=commands)
@settings(max_examples=300)
def test_encode_decode_round_trip(address: int, command: Command) -> None:
    frame = encode(address, command)
    data = frame.to_bytes()
    assert len(data) == 8
    assert (data[0], data[1], data[6]) == (0xB0, address - 1, 0xBF)
    parsed = Frame.from_bytes(data)
    assert parsed == frame
    assert decode(parsed) == command


@given(address=addresses, command=st.one_of(moves, st.sampled_from(FIXED_COMMANDS)))
@settings(max_examples=200)
def test_named_commands_keep_every_byte_below_0x80(address: int, command: Command) -> None:
    # Why a checksum of 0xB0 / 0xBF takes an unnamed command (see test_vectors).
    data = encode(address, command).to_bytes()
    assert all(b < 0x80 for b in data[1:6])
    assert data[7] < 0x80


@given(command=commands)
@settings(max_examples=300)
def test_describe_parse_round_trip(command: Command) -> None:
    text = describe(command)
    if isinstance(command, UnknownAdditional) and reserved_preset_verb(command):
        with pytest.raises(ProtocolError, match="reserved by the spec"):
            parse_command(text.split())
        return
    assert parse_command(text.split()) == command
    # People type in either case.
    assert parse_command(text.upper().split()) == command


@given(
    address=addresses,
    payload=st.tuples(*(st.integers(0, 255) for _ in range(4))),
)
@settings(max_examples=500)
def test_any_lawful_frame_decodes_or_says_why_not(
    address: int, payload: tuple[int, int, int, int]
) -> None:
    frame = Frame(address, *payload)
    try:
        command = decode(frame)
    except FrameError as err:
        assert str(err)
        assert not payload[1] & 0x01, "additional frames always decode"
        return
    if isinstance(command, Stop):
        assert payload[0] & 0x0F == 0 and payload[1] & 0x7E == 0
    else:
        # Bytes -> command -> bytes is the identity for everything but the stop.
        assert encode(address, command) == frame
