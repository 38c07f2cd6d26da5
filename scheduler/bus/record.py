"""The line-record format: what ``bbv monitor`` prints and ``bbv replay`` reads back.

Pure: strings and values, no I/O. A record is one time-stamped observation of a line::

    2026-01-01T00:00:00.123456+00:00  B0 00 00 07 00 03 BF 0B  address 1: goto 3
    2026-01-01T00:00:00.131790+00:00  skipped 3 byte(s): 12 34 56
    2026-01-01T00:00:00.140123+00:00  skipped 8 byte(s): B0 00 00 07 00 03 BF 0C (checksum ...)

or the same as a JSON object per line (``at``, ``address``, ``hex``, ``kind``,
``command``; ``skipped`` for garbage, with ``why`` when it started like a frame;
``error`` for an unlawful frame). Replay also
takes plain hex lines (one or more whole frames each). Blank lines and lines starting
with ``#`` are ignored, and so are ``skipped`` records: they were never frames.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from scheduler.errors import FrameError, ProtocolError, RecordError
from scheduler.protocol import (
    FRAME_LEN,
    Command,
    Frame,
    decode,
    describe,
    explain,
    parse_hex,
)


@dataclass(frozen=True, slots=True)
class Record:
    """One frame read from a record file; ``at`` is None for plain hex lines."""

    line: int
    at: datetime | None
    frame: Frame
    command: Command


def spaced_hex(data: bytes) -> str:
    return " ".join(f"{b:02X}" for b in data)


def frame_text(at: datetime, frame: Frame) -> str:
    """The text record of a frame, saying what it carries (or why it is unlawful)."""
    try:
        meaning = describe(decode(frame))
    except FrameError as err:
        meaning = f"unlawful: {err}"
    return f"{at.isoformat()}  {frame.hex()}  address {frame.address}: {meaning}"


def garbage_text(at: datetime, data: bytes) -> str:
    why = explain(data)
    tail = f" ({why})" if why else ""
    return f"{at.isoformat()}  skipped {len(data)} byte(s): {spaced_hex(data)}{tail}"


def frame_json(at: datetime, frame: Frame) -> dict[str, Any]:
    out: dict[str, Any] = {"at": at.isoformat(), "address": frame.address, "hex": frame.hex()}
    try:
        command = decode(frame)
    except FrameError as err:
        out["error"] = str(err)
    else:
        out["kind"] = command.kind
        out["command"] = describe(command)
    return out


def garbage_json(at: datetime, data: bytes) -> dict[str, Any]:
    out: dict[str, Any] = {"at": at.isoformat(), "skipped": spaced_hex(data), "bytes": len(data)}
    why = explain(data)
    if why:
        out["why"] = why
    return out


def parse_records(lines: Iterable[str], source: str) -> list[Record]:
    """Every frame in ``lines``; RecordError naming ``source:line`` at the first bad one."""
    out: list[Record] = []
    for number, raw in enumerate(lines, start=1):
        text = raw.strip()
        if not text or text.startswith("#"):
            continue
        try:
            out.extend(_parse_line(text, number))
        except (RecordError, FrameError, ValueError) as err:
            raise RecordError(f"{source}:{number}: {err}") from err
    return out


def _parse_line(text: str, number: int) -> list[Record]:
    if text.startswith(("{", "[")):
        return _parse_json(text, number)
    head, _, rest = text.partition(" ")
    at = _timestamp(head) if "T" in head and ":" in head else None
    body = rest.strip() if at is not None else text
    if body.startswith("skipped"):
        return []
    # The text after the hex ("address 1: goto 3") is for people; the bytes decide.
    hex_part = body.split("address", 1)[0]
    return _frames(_hex(hex_part), at, number)


def _parse_json(text: str, number: int) -> list[Record]:
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as err:
        raise RecordError(f"not valid JSON ({err.msg} at column {err.colno})") from None
    if not isinstance(obj, dict):
        raise RecordError("a JSON record must be an object")
    if "skipped" in obj:
        return []
    if not isinstance(obj.get("hex"), str):
        raise RecordError('a JSON record needs "hex" (the frame\'s bytes)')
    stamp = obj.get("at")
    if stamp is not None and not isinstance(stamp, str):
        raise RecordError('"at" must be an ISO 8601 time stamp')
    return _frames(_hex(obj["hex"]), _timestamp(stamp) if stamp else None, number)


def _timestamp(text: str) -> datetime:
    try:
        at = datetime.fromisoformat(text)
    except ValueError:
        raise RecordError(f"not an ISO 8601 time stamp: {text[:40]!r}") from None
    return at if at.tzinfo is not None else at.replace(tzinfo=UTC)


def _hex(text: str) -> bytes:
    try:
        data = parse_hex(text)
    except ProtocolError as err:
        raise RecordError(str(err)) from None
    if not data:
        raise RecordError("no frame bytes on the line")
    return data


def _frames(data: bytes, at: datetime | None, number: int) -> list[Record]:
    if len(data) % FRAME_LEN:
        raise RecordError(f"{len(data)} bytes is not a whole number of {FRAME_LEN}-byte frames")
    out: list[Record] = []
    for offset in range(0, len(data), FRAME_LEN):
        frame = Frame.from_bytes(data[offset : offset + FRAME_LEN])
        out.append(Record(number, at, frame, decode(frame)))
    return out
