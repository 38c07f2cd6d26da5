"""``bbv frame`` and ``bbv decode``: the codec from the command line."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from scheduler.cli.output import emit, emit_json, warn
from scheduler.errors import FrameError, ProtocolError
from scheduler.protocol import (
    Frame,
    Garbage,
    PositionReport,
    WireReader,
    decode,
    describe,
    encode,
    explain,
    parse_command,
)
from scheduler.protocol.commands import Command
from scheduler.protocol.frame import check_address
from scheduler.protocol.text import __doc__ as GRAMMAR
from scheduler.protocol.text import number, parse_hex

_EPILOG = "command words:\n" + "\n".join((GRAMMAR or "").splitlines()[4:])

_FRAME_EXAMPLES = """
examples:
  bbv frame 1 goto 3                  B0 00 00 07 00 03 BF 0B
  bbv frame 96 wash on                B0 5F 00 09 00 03 BF 5A
  bbv frame 12 move left up speed=0x10
  bbv frame 1 goto 3 --json           {"address": 1, "command": "goto 3", ...}
"""

_DECODE_EPILOG = """
Hex may be spaced or not ("B0 00 ..", "B000..", "0xB0,0x00"); every token must hold
whole bytes. 8-byte command frames and 12-byte REPORT POSITION answers are decoded;
bytes that are neither are reported as skipped.

exit status: 0 when every byte was a lawful frame or answer, 1 when anything was
skipped or unlawful (after printing what was found) or the input is not hex.

examples:
  bbv decode B0 00 00 07 00 03 BF 0B
  bbv decode B0 02 05 58 05 7F 00 00 04 00 BF 2E      (an answer from address 3)
  echo B00000070003BF0B | bbv decode --json
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "frame",
        help="print the 8-byte frame for a command",
        description="Print the frame that sends COMMAND to ADDRESS (1-96), as hex bytes.",
        epilog=_EPILOG + "\n" + _FRAME_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("address", help="camera address 1-96")
    # "+" rather than REMAINDER, so that "--json" after the words is still an option.
    p.add_argument("words", nargs="+", metavar="COMMAND", help="command words (see below)")
    p.add_argument("--json", action="store_true", help="print a JSON object instead")
    p.set_defaults(handler=_frame)

    p = sub.add_parser(
        "decode",
        help="decode hex bytes (arguments or stdin) into commands and position answers",
        description=(
            "Decode frames and REPORT POSITION answers from hex bytes given as arguments "
            "or on stdin. Prints one per line and says what it skipped."
        ),
        epilog=_DECODE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("hex", nargs="*", help="hex bytes, e.g. B0 00 00 07 00 03 BF 0B")
    p.add_argument("--json", action="store_true", help="print JSON lines")
    p.set_defaults(handler=_decode)


def parse_address(text: str) -> int:
    return check_address(number(text, "address"))


def command_from_words(words: list[str]) -> Command:
    return parse_command(words)


def frame_json(frame: Frame, command: Command | None, error: str | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"address": frame.address, "hex": frame.hex()}
    if command is not None:
        out["kind"] = command.kind
        out["command"] = describe(command)
        if command.spec_note:
            out["note"] = command.spec_note
    if error is not None:
        out["error"] = error
    return out


def _frame(args: argparse.Namespace) -> int:
    address = parse_address(args.address)
    command = command_from_words(args.words)
    frame = encode(address, command)
    if args.json:
        emit_json(frame_json(frame, decode(frame)))
    else:
        emit(frame.hex())
        if command.spec_note:
            warn(f"bbv: note: {command.spec_note}")
    return 0


def report_json(report: PositionReport) -> dict[str, Any]:
    return {
        "address": report.address,
        "hex": report.to_bytes().hex(" ").upper(),
        "kind": "position",
        **report_values(report),
    }


def report_values(report: PositionReport) -> dict[str, int]:
    return {name: getattr(report, name) for name in ("pan", "tilt", "zoom", "focus")}


def report_text(report: PositionReport) -> str:
    words = " ".join(f"{name} {value}" for name, value in report_values(report).items())
    return f"{report.to_bytes().hex(' ').upper()}  address {report.address}: position {words}"


def _decode(args: argparse.Namespace) -> int:
    data = parse_hex(" ".join(args.hex) if args.hex else sys.stdin.read())
    reader = WireReader()
    unlawful = 0
    for item in [*reader.feed(data), *reader.flush()]:
        if isinstance(item, PositionReport):
            if args.json:
                emit_json(report_json(item))
            else:
                emit(report_text(item))
            continue
        if isinstance(item, Garbage):
            why = explain(item.data)
            if args.json:
                emit_json(
                    {"skipped": item.hex(), "bytes": len(item.data)} | ({"why": why} if why else {})
                )
            else:
                emit(
                    f"skipped {len(item.data)} byte(s): {item.hex()}" + (f" ({why})" if why else "")
                )
            continue
        try:
            command: Command | None = decode(item)
            error = None
        except FrameError as err:
            command, error = None, str(err)
            unlawful += 1
        if args.json:
            emit_json(frame_json(item, command, error))
        elif command is not None:
            emit(f"{item.hex()}  address {item.address}: {describe(command)}")
        else:
            emit(f"{item.hex()}  address {item.address}: unlawful: {error}")
    if not data:
        raise ProtocolError("no hex bytes given (as arguments or on stdin)")
    if not reader.frames and not reader.reports:
        raise ProtocolError(
            f"no frame or position answer found in the input ({reader.skipped} byte(s) skipped)"
        )
    if reader.skipped or unlawful:
        answers = f" and {reader.reports} position answer(s)" if reader.reports else ""
        raise ProtocolError(
            f"{reader.frames} frame(s){answers} found, {unlawful} unlawful, "
            f"{reader.skipped} byte(s) skipped"
        )
    return 0
