"""``bbv frame`` and ``bbv decode``: the codec from the command line."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from scheduler.cli.output import emit, emit_json
from scheduler.errors import FrameError, ProtocolError
from scheduler.protocol import Frame, FrameReader, Garbage, decode, describe, encode, parse_command
from scheduler.protocol.commands import Command
from scheduler.protocol.frame import check_address
from scheduler.protocol.text import __doc__ as GRAMMAR
from scheduler.protocol.text import number

_EPILOG = "command words:\n" + "\n".join((GRAMMAR or "").splitlines()[4:])


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "frame",
        help="print the 8-byte frame for a command",
        description="Print the frame that sends COMMAND to ADDRESS (1-96), as hex bytes.",
        epilog=_EPILOG + "\n\nexample: bbv frame 1 goto 3   ->   B0 00 00 07 00 03 BF 0B",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("address", help="camera address 1-96")
    p.add_argument("words", nargs=argparse.REMAINDER, metavar="COMMAND", help="command words")
    p.add_argument("--json", action="store_true", help="print a JSON object instead")
    p.set_defaults(handler=_frame)

    p = sub.add_parser(
        "decode",
        help="decode hex bytes (arguments or stdin) into commands",
        description=(
            "Decode frames from hex bytes given as arguments or on stdin (spaces optional). "
            "Prints one frame per line and says what it skipped."
        ),
        epilog="example: bbv decode B0 00 00 07 00 03 BF 0B",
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
    if error is not None:
        out["error"] = error
    return out


def _frame(args: argparse.Namespace) -> int:
    address = parse_address(args.address)
    frame = encode(address, command_from_words(args.words))
    if args.json:
        emit_json(frame_json(frame, decode(frame)))
    else:
        emit(frame.hex())
    return 0


def parse_hex(text: str) -> bytes:
    cleaned = "".join(text.replace(",", " ").replace("0x", " ").replace("0X", " ").split())
    if len(cleaned) % 2:
        raise ProtocolError(f"odd number of hex digits in {text.strip()[:40]!r}")
    try:
        return bytes.fromhex(cleaned)
    except ValueError:
        raise ProtocolError(f"not hex: {text.strip()[:40]!r}") from None


def _decode(args: argparse.Namespace) -> int:
    data = parse_hex(" ".join(args.hex) if args.hex else sys.stdin.read())
    reader = FrameReader()
    items = [*reader.feed(data), *reader.flush()]
    bad = 0
    for item in items:
        if isinstance(item, Garbage):
            bad += 1
            if args.json:
                emit_json({"skipped": item.hex()})
            else:
                emit(f"skipped {len(item.data)} byte(s): {item.hex()}")
            continue
        try:
            command: Command | None = decode(item)
            error = None
        except FrameError as err:
            command, error = None, str(err)
            bad += 1
        if args.json:
            emit_json(frame_json(item, command, error))
        elif command is not None:
            emit(f"{item.hex()}  address {item.address}: {describe(command)}")
        else:
            emit(f"{item.hex()}  address {item.address}: unlawful: {error}")
    if not reader.frames:
        raise ProtocolError("no frame found in the input")
    return 0
