"""Byte vectors for every row of the BBV spec, in both directions.

Every expected frame below was worked out by hand from the spec text
(checksum = 0x0F ^ address byte ^ b3 ^ b4 ^ b5 ^ b6, since STX ^ ETX = 0x0F), not
produced by the codec. Each row says why it is there.
"""

from __future__ import annotations

import pytest

from scheduler.protocol import (
    Autopan,
    Aux,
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
    encode,
)

# Speeds 0x30 / 0x10 differ, so a swap of bytes 5 and 6 cannot pass unnoticed.
P, T = 0x30, 0x10

# (address, command, expected frame, reason)
VECTORS: list[tuple[int, Command, str, str]] = [
    # Manual movement: one bit at a time (byte 4 bits 1-6, byte 3 bits 0-3).
    (1, Move(pan=Pan.LEFT, pan_speed=P, tilt_speed=T), "B0 00 00 04 30 10 BF 2B", "b4 bit 2"),
    (1, Move(pan=Pan.RIGHT, pan_speed=P, tilt_speed=T), "B0 00 00 02 30 10 BF 2D", "b4 bit 1"),
    (1, Move(tilt=Tilt.UP, pan_speed=P, tilt_speed=T), "B0 00 00 08 30 10 BF 27", "b4 bit 3"),
    (1, Move(tilt=Tilt.DOWN, pan_speed=P, tilt_speed=T), "B0 00 00 10 30 10 BF 3F", "b4 bit 4"),
    (1, Move(zoom=Zoom.IN, pan_speed=P, tilt_speed=T), "B0 00 00 20 30 10 BF 0F", "b4 bit 5 tele"),
    (1, Move(zoom=Zoom.OUT, pan_speed=P, tilt_speed=T), "B0 00 00 40 30 10 BF 6F", "b4 bit 6 wide"),
    (1, Move(focus=Focus.NEAR, pan_speed=P, tilt_speed=T), "B0 00 01 00 30 10 BF 2E", "b3 bit 0"),
    (1, Move(focus=Focus.FAR, pan_speed=P, tilt_speed=T), "B0 00 02 00 30 10 BF 2D", "b3 bit 1"),
    (1, Move(iris=Iris.OPEN, pan_speed=P, tilt_speed=T), "B0 00 04 00 30 10 BF 2B", "b3 bit 2"),
    (1, Move(iris=Iris.CLOSE, pan_speed=P, tilt_speed=T), "B0 00 08 00 30 10 BF 27", "b3 bit 3"),
    # Diagonals as MegaPower's BBV appendix prints them (b4 0x0C / 0x14 / 0x0A / 0x12).
    (
        1,
        Move(pan=Pan.LEFT, tilt=Tilt.UP, pan_speed=P, tilt_speed=T),
        "B0 00 00 0C 30 10 BF 23",
        "MegaPower diagonal 0x0C: left + up",
    ),
    (
        1,
        Move(pan=Pan.LEFT, tilt=Tilt.DOWN, pan_speed=P, tilt_speed=T),
        "B0 00 00 14 30 10 BF 3B",
        "MegaPower diagonal 0x14: left + down",
    ),
    (
        1,
        Move(pan=Pan.RIGHT, tilt=Tilt.UP, pan_speed=P, tilt_speed=T),
        "B0 00 00 0A 30 10 BF 25",
        "MegaPower diagonal 0x0A: right + up",
    ),
    (
        1,
        Move(pan=Pan.RIGHT, tilt=Tilt.DOWN, pan_speed=P, tilt_speed=T),
        "B0 00 00 12 30 10 BF 3D",
        "MegaPower diagonal 0x12: right + down",
    ),
    (
        1,
        Move(pan=Pan.LEFT, tilt=Tilt.DOWN, pan_speed=0x40, tilt_speed=0x24),
        "B0 00 00 14 40 24 BF 7F",
        "StarCard debug decode CAM=00 W3=00 W4=14 W5=40 W6=24 of real input",
    ),
    (
        1,
        Move(pan=Pan.RIGHT, tilt=Tilt.UP, pan_speed=0x40, tilt_speed=0x3F),
        "B0 00 00 0A 40 3F BF 7A",
        "fastest speeds: pan 0x40, tilt 0x3F (the two ranges differ)",
    ),
    (
        1,
        Move(pan=Pan.LEFT, tilt=Tilt.UP, pan_speed=0, tilt_speed=0),
        "B0 00 00 0C 00 00 BF 03",
        "slowest speeds 0x00 still move: only the movement bits make a stop",
    ),
    (1, Move(pan=Pan.LEFT), "B0 00 00 04 20 20 BF 0B", "default speed 0x20 on both axes"),
    (
        1,
        Move(Pan.LEFT, Tilt.DOWN, Zoom.IN, Focus.FAR, Iris.CLOSE, pan_speed=1, tilt_speed=2),
        "B0 00 0A 34 01 02 BF 32",
        "every axis at once, in both bytes",
    ),
    (
        1,
        Move(zoom=Zoom.IN, focus=Focus.NEAR),
        "B0 00 01 20 20 20 BF 2E",
        "lens only: zoom and focus with no pan or tilt",
    ),
    (1, Stop(), "B0 00 00 00 00 00 BF 0F", "stop: the all-zero manual frame"),
    (96, Stop(), "B0 5F 00 00 00 00 BF 50", "stop to the last address"),
    # Presets at both ends of 1-32.
    (1, SavePreset(1), "B0 00 00 03 00 01 BF 0D", "save preset 1"),
    (1, SavePreset(32), "B0 00 00 03 00 20 BF 2C", "save preset 32"),
    (1, ErasePreset(1), "B0 00 00 05 00 01 BF 0B", "erase preset 1"),
    (1, ErasePreset(32), "B0 00 00 05 00 20 BF 2A", "erase preset 32"),
    (1, GotoPreset(1), "B0 00 00 07 00 01 BF 09", "go to preset 1"),
    (1, GotoPreset(3), "B0 00 00 07 00 03 BF 0B", "the example of the issue"),
    (1, GotoPreset(32), "B0 00 00 07 00 20 BF 28", "go to preset 32"),
    # Named relays, after the 24June04 correction: lights 1, wiper 2, wash 3.
    (1, AuxOn(Aux.LIGHTS), "B0 00 00 09 00 01 BF 07", "lights on = aux 1 on (24June04)"),
    (1, AuxOff(Aux.LIGHTS), "B0 00 00 0B 00 01 BF 05", "lights off = aux 1 off (24June04)"),
    (1, AuxOn(Aux.WIPER), "B0 00 00 09 00 02 BF 04", "wiper on = aux 2 on"),
    (1, AuxOff(Aux.WIPER), "B0 00 00 0B 00 02 BF 06", "wiper off = aux 2 off"),
    (1, AuxOn(Aux.WASH), "B0 00 00 09 00 03 BF 05", "wash on = aux 3 on (24June04)"),
    (1, AuxOff(Aux.WASH), "B0 00 00 0B 00 03 BF 07", "wash off = aux 3 off (24June04)"),
    # Every auxiliary 1-8, on (0x09) and off (0x0B).
    (1, AuxOn(1), "B0 00 00 09 00 01 BF 07", "aux 1 on"),
    (1, AuxOn(2), "B0 00 00 09 00 02 BF 04", "aux 2 on"),
    (1, AuxOn(3), "B0 00 00 09 00 03 BF 05", "aux 3 on"),
    (1, AuxOn(4), "B0 00 00 09 00 04 BF 02", "aux 4 on"),
    (1, AuxOn(5), "B0 00 00 09 00 05 BF 03", "aux 5 on"),
    (1, AuxOn(6), "B0 00 00 09 00 06 BF 00", "aux 6 on: checksum 0x00"),
    (1, AuxOn(7), "B0 00 00 09 00 07 BF 01", "aux 7 on"),
    (1, AuxOn(8), "B0 00 00 09 00 08 BF 0E", "aux 8 on, the last"),
    (1, AuxOff(1), "B0 00 00 0B 00 01 BF 05", "aux 1 off"),
    (1, AuxOff(2), "B0 00 00 0B 00 02 BF 06", "aux 2 off"),
    (1, AuxOff(3), "B0 00 00 0B 00 03 BF 07", "aux 3 off"),
    (1, AuxOff(4), "B0 00 00 0B 00 04 BF 00", "aux 4 off: checksum 0x00"),
    (1, AuxOff(5), "B0 00 00 0B 00 05 BF 01", "aux 5 off"),
    (1, AuxOff(6), "B0 00 00 0B 00 06 BF 02", "aux 6 off"),
    (1, AuxOff(7), "B0 00 00 0B 00 07 BF 03", "aux 7 off"),
    (1, AuxOff(8), "B0 00 00 0B 00 08 BF 0C", "aux 8 off, the last"),
    # Zoom lens speed 0-3 (opcode 0x25).
    (1, ZoomLensSpeed(0), "B0 00 00 25 00 00 BF 2A", "zoom lens speed 0"),
    (1, ZoomLensSpeed(1), "B0 00 00 25 00 01 BF 2B", "zoom lens speed 1"),
    (1, ZoomLensSpeed(2), "B0 00 00 25 00 02 BF 28", "zoom lens speed 2"),
    (1, ZoomLensSpeed(3), "B0 00 00 25 00 03 BF 29", "zoom lens speed 3"),
    # Functions that borrow preset numbers.
    (1, Autopan(), "B0 00 00 07 00 63 BF 6B", "autopan = go to preset 99"),
    (1, RunPatrol(1), "B0 00 00 07 00 61 BF 69", "run patrol 1 = go to preset 97"),
    (1, RunPatrol(2), "B0 00 00 07 00 62 BF 6A", "run patrol 2 = go to preset 98"),
    (1, DisplayMenu(), "B0 00 00 03 00 5F BF 53", "display menu = save preset 95"),
    (1, Tx1500Key(2), "B0 00 00 07 00 21 BF 29", "TX1500 2# = go to preset 33"),
    (1, Tx1500Key(3), "B0 00 00 07 00 5E BF 56", "TX1500 3# = go to preset 94"),
    (1, Tx1500Key(4), "B0 00 00 0F 00 00 BF 00", "TX1500 4# = opcode 0x0F, its own row"),
    (1, ReportPosition(), "B0 00 00 03 00 63 BF 6F", "report position = save preset 99"),
    # Addresses: the person's 1-96 is the wire's 0x00-0x5F.
    (96, GotoPreset(3), "B0 5F 00 07 00 03 BF 54", "address 96 is wire byte 0x5F"),
    (2, Stop(), "B0 01 00 00 00 00 BF 0E", "address 2 is wire byte 0x01"),
    (96, AuxOn(Aux.WASH), "B0 5F 00 09 00 03 BF 5A", "wash on at the last address"),
    # Checksums that are themselves STX or ETX. Every named command keeps bytes 2-6
    # below 0x80, so its checksum is below 0x80 as well: only an unnamed additional
    # command with a high byte can produce them.
    (
        1,
        UnknownAdditional(0x00, 0xBF, 0x00, 0x00),
        "B0 00 00 BF 00 00 BF B0",
        "checksum 0xB0 (and an ETX-valued byte 4)",
    ),
    (1, UnknownAdditional(0x00, 0x81, 0x00, 0x3E), "B0 00 00 81 00 3E BF B0", "checksum 0xB0"),
    (2, UnknownAdditional(0x00, 0xB1, 0x00, 0x00), "B0 01 00 B1 00 00 BF BF", "checksum 0xBF"),
    # Lawful additional frames the spec does not name.
    (1, UnknownAdditional(0, 0x07, 0, 0x00), "B0 00 00 07 00 00 BF 08", "go to preset 0"),
    (1, UnknownAdditional(0, 0x07, 0, 0x60), "B0 00 00 07 00 60 BF 68", "go to preset 96"),
    (1, UnknownAdditional(0, 0x03, 0, 0x21), "B0 00 00 03 00 21 BF 2D", "save 33 is not 2#"),
    (1, UnknownAdditional(0, 0x09, 0, 0x09), "B0 00 00 09 00 09 BF 0F", "aux 9 on"),
    (1, UnknownAdditional(0, 0x25, 0, 0x04), "B0 00 00 25 00 04 BF 2E", "zoom lens speed 4"),
    (1, UnknownAdditional(0, 0x0F, 0, 0x01), "B0 00 00 0F 00 01 BF 01", "4# with an argument"),
    (1, UnknownAdditional(0x01, 0x07, 0, 0x03), "B0 00 01 07 00 03 BF 0A", "goto 3, byte 3 set"),
    (1, UnknownAdditional(0, 0x07, 0x01, 0x03), "B0 00 00 07 01 03 BF 0A", "goto 3, byte 5 set"),
    (1, UnknownAdditional(0, 0x01, 0, 0), "B0 00 00 01 00 00 BF 0E", "bare additional bit"),
]

IDS = [reason for _, _, _, reason in VECTORS]


@pytest.mark.parametrize(("address", "command", "expected", "reason"), VECTORS, ids=IDS)
def test_encode_gives_the_spec_bytes(
    address: int, command: Command, expected: str, reason: str
) -> None:
    frame = encode(address, command)
    assert frame.hex() == expected, reason
    assert frame.to_bytes() == bytes.fromhex(expected), reason


@pytest.mark.parametrize(("address", "command", "expected", "reason"), VECTORS, ids=IDS)
def test_decode_gives_the_command(
    address: int, command: Command, expected: str, reason: str
) -> None:
    frame = Frame.from_bytes(bytes.fromhex(expected))
    assert frame.address == address, reason
    assert decode(frame) == command, reason
    assert type(decode(frame)) is type(command), reason


# Lawful manual frames whose bytes do not come back identical from the command.
STOPS_WITH_SPEEDS = [
    ("B0 00 00 00 20 10 BF 3F", "speed bytes in range but no movement bit: still the stop"),
    ("B0 00 00 00 40 3F BF 70", "the fastest speeds and no movement bit: still the stop"),
]


@pytest.mark.parametrize(
    ("data", "reason"), STOPS_WITH_SPEEDS, ids=[r for _, r in STOPS_WITH_SPEEDS]
)
def test_stop_is_any_manual_frame_without_movement_bits(data: str, reason: str) -> None:
    assert decode(Frame.from_bytes(bytes.fromhex(data))) == Stop(), reason


def test_named_aux_outputs_follow_the_24june04_correction() -> None:
    # The earlier revision had lights and wash the other way round.
    assert (int(Aux.LIGHTS), int(Aux.WIPER), int(Aux.WASH)) == (1, 2, 3)


def test_checksum_property_matches_the_last_byte() -> None:
    frame = Frame.from_bytes(bytes.fromhex("B0 01 00 B1 00 00 BF BF"))
    assert frame.checksum == 0xBF
