"""The BBV RS422 telemetry protocol: pure values and codecs, no I/O.

``frame`` holds the 8-byte frame, ``commands`` one typed command per spec row,
``position`` the proposed 12-byte REPORT POSITION answer, ``stream`` the readers that
hunt frames in a byte stream, ``text`` the words people type for commands.
"""

from scheduler.protocol.commands import (
    Autopan,
    Aux,
    AuxOff,
    AuxOn,
    Command,
    DisplayMenu,
    ErasePreset,
    Focus,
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
from scheduler.protocol.frame import ADDRESS_MAX, ADDRESS_MIN, ETX, FRAME_LEN, STX, Frame
from scheduler.protocol.position import PositionReport
from scheduler.protocol.stream import FrameReader, Garbage, PositionReader, WireReader, explain
from scheduler.protocol.text import describe, parse_command, parse_hex

__all__ = [
    "ADDRESS_MAX",
    "ADDRESS_MIN",
    "ETX",
    "FRAME_LEN",
    "STX",
    "Autopan",
    "Aux",
    "AuxOff",
    "AuxOn",
    "Command",
    "DisplayMenu",
    "ErasePreset",
    "Focus",
    "Frame",
    "FrameReader",
    "Garbage",
    "GotoPreset",
    "Iris",
    "Move",
    "Pan",
    "PositionReader",
    "PositionReport",
    "ReportPosition",
    "RunPatrol",
    "SavePreset",
    "Stop",
    "Tilt",
    "Tx1500Key",
    "UnknownAdditional",
    "WireReader",
    "Zoom",
    "ZoomLensSpeed",
    "decode",
    "describe",
    "encode",
    "explain",
    "parse_command",
    "parse_hex",
]
