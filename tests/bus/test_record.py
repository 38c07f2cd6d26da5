"""The line-record format of bbv monitor / bbv replay."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta

import pytest

from scheduler.bus.record import (
    frame_json,
    frame_text,
    garbage_json,
    garbage_text,
    parse_records,
)
from scheduler.errors import RecordError
from scheduler.protocol import Frame, GotoPreset, Stop

AT = datetime(2026, 3, 1, 22, 0, 0, 123456, tzinfo=UTC)
GOTO_3 = "B0 00 00 07 00 03 BF 0B"  # address 1, goto 3 (bbv frame 1 goto 3)
STOP_12 = "B0 0B 00 00 00 00 BF 04"  # address 12, stop: 0x0F ^ 0x0B = 0x04


def test_text_record_reads() -> None:
    frame = Frame.from_bytes(bytes.fromhex(GOTO_3))
    assert frame_text(AT, frame) == f"2026-03-01T22:00:00.123456+00:00  {GOTO_3}  address 1: goto 3"
    assert (
        garbage_text(AT, b"\x12\x34")
        == "2026-03-01T22:00:00.123456+00:00  skipped 2 byte(s): 12 34"
    )


def test_unlawful_frame_says_why() -> None:
    both = Frame(1, 0, 0x06, 0x20, 0x20)  # pan left and right at once
    assert "unlawful: pan left and pan right are both set" in frame_text(AT, both)
    assert "pan left and pan right" in frame_json(AT, both)["error"]


def test_text_and_json_records_parse_back() -> None:
    frame = Frame.from_bytes(bytes.fromhex(GOTO_3))
    later = AT + timedelta(seconds=1.5)
    lines = [
        frame_text(AT, frame),
        garbage_text(AT, b"\x99"),
        json.dumps(frame_json(later, Frame.from_bytes(bytes.fromhex(STOP_12)))),
        json.dumps(garbage_json(later, b"\x01")),
    ]
    records = parse_records(lines, "line.txt")
    assert [(r.line, r.at, r.frame.address, r.command) for r in records] == [
        (1, AT, 1, GotoPreset(3)),
        (3, later, 12, Stop()),
    ]


def test_plain_hex_lines_with_comments_and_several_frames() -> None:
    lines = ["# a recording", "", GOTO_3, f"{STOP_12} {GOTO_3}", "b00b000000 00bf04"]
    records = parse_records(lines, "hex.txt")
    assert [(r.line, r.frame.address, r.at) for r in records] == [
        (3, 1, None),
        (4, 12, None),
        (4, 1, None),
        (5, 12, None),
    ]


def test_naive_time_stamps_are_taken_as_utc() -> None:
    (record,) = parse_records([f"2026-03-01T22:00:00  {GOTO_3}"], "x")
    assert record.at == datetime(2026, 3, 1, 22, tzinfo=UTC)


# (line, message after "f.txt:2: ", why)
BAD_LINES = [
    ("B0 00 00 07", "4 bytes is not a whole number of 8-byte frames", "a partial frame"),
    ("B0 00 00 07 00 03 BF 0C", "checksum is 0x0C, expected 0x0B", "bad checksum"),
    ("B0 0 0 07 00 03 BF 0B", "hex token '0' has an odd number of digits", "split digits"),
    ("B0 ZZ", "not hex: 'ZZ'", "not hex"),
    ("B0 00 00 06 20 20 BF 09", "pan left and pan right are both set", "unlawful manual frame"),
    ("{not json", "not valid JSON", "broken JSON"),
    ('{"at": "2026-03-01T22:00:00"}', 'a JSON record needs "hex"', "JSON without bytes"),
    ('["B0"]', "a JSON record must be an object", "JSON array"),
    (f'{{"at": 5, "hex": "{GOTO_3}"}}', '"at" must be an ISO 8601 time stamp', "numeric stamp"),
    (f"2026-13-01T22:00:00 {GOTO_3}", "not an ISO 8601 time stamp", "month 13"),
]


@pytest.mark.parametrize(("text", "message", "why"), BAD_LINES)
def test_bad_line_names_file_and_line(text: str, message: str, why: str) -> None:
    with pytest.raises(RecordError) as caught:
        parse_records([GOTO_3, text], "f.txt")
    assert str(caught.value).startswith(f"f.txt:2: {message}"), why
