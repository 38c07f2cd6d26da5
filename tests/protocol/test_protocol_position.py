"""The proposed 12-byte REPORT POSITION answer: layout, refusals, hunting."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scheduler.errors import FrameError
from scheduler.protocol import Garbage, PositionReader, PositionReport

AXES = ("pan", "tilt", "zoom", "focus")
# Offsets of each axis's HIGH byte; its LOW byte follows (spec: "PAN HIGH, PAN LOW, ...").
HIGH_AT = {"pan": 2, "tilt": 4, "zoom": 6, "focus": 8}

# (report, expected bytes, reason): checksums worked out by hand (0x0F ^ bytes 2-10).
VECTORS: list[tuple[PositionReport, str, str]] = [
    (PositionReport(1, 0, 0, 0, 0), "B0 00 00 00 00 00 00 00 00 00 BF 0F", "all at the low stop"),
    (PositionReport(1, 1023, 0, 0, 0), "B0 00 07 7F 00 00 00 00 00 00 BF 77", "pan at 1023"),
    (
        PositionReport(1, 128, 0, 0, 0),
        "B0 00 01 00 00 00 00 00 00 00 BF 0E",
        "value bit 7 is HIGH bit 0",
    ),
    (PositionReport(1, 0, 127, 0, 0), "B0 00 00 00 00 7F 00 00 00 00 BF 70", "tilt 127: LOW only"),
    (
        PositionReport(1, 0, 0, 512, 0),
        "B0 00 00 00 00 00 04 00 00 00 BF 0B",
        "value bit 9 is HIGH bit 2",
    ),
    (PositionReport(1, 0, 0, 0, 682), "B0 00 00 00 00 00 00 00 05 2A BF 20", "focus 0b1010101010"),
    (
        PositionReport(96, 1, 2, 3, 4),
        "B0 5F 00 01 00 02 00 03 00 04 BF 54",
        "address 96, axis order",
    ),
]


@pytest.mark.parametrize(("report", "expected", "reason"), VECTORS, ids=[r for *_, r in VECTORS])
def test_position_vectors(report: PositionReport, expected: str, reason: str) -> None:
    assert report.to_bytes() == bytes.fromhex(expected), reason
    assert PositionReport.from_bytes(bytes.fromhex(expected)) == report, reason


@pytest.mark.parametrize("axis", AXES)
def test_every_value_of_every_axis_has_the_spec_layout(axis: str) -> None:
    # Exhaustive over 0-1023: HIGH bits 0-2 = value bits 7-9, LOW bits 0-6 = value bits 0-6.
    for value in range(1024):
        report = PositionReport(1, **{a: value if a == axis else 0 for a in AXES})
        data = report.to_bytes()
        high, low = data[HIGH_AT[axis]], data[HIGH_AT[axis] + 1]
        assert high & 0xF8 == 0 and low & 0x80 == 0
        assert [(high >> i) & 1 for i in range(3)] == [(value >> (7 + i)) & 1 for i in range(3)]
        assert [(low >> i) & 1 for i in range(7)] == [(value >> i) & 1 for i in range(7)]
        assert PositionReport.from_bytes(data) == report


values = st.integers(0, 1023)
reports = st.builds(PositionReport, st.integers(1, 96), values, values, values, values)


@given(report=reports)
@settings(max_examples=300)
def test_round_trip(report: PositionReport) -> None:
    data = report.to_bytes()
    assert len(data) == 12 and (data[0], data[10]) == (0xB0, 0xBF)
    assert PositionReport.from_bytes(data) == report


BAD_REPORTS: list[tuple[str, str, str]] = [
    ("B0 00 00 00 00 00 00 00 00 00 BF", "12 bytes, got 11", "one byte short"),
    ("A0 00 00 00 00 00 00 00 00 00 BF 1F", "byte 1 must be STX 0xB0", "wrong STX"),
    ("B0 00 00 00 00 00 00 00 00 00 BE 0E", "byte 11 must be ETX 0xBF", "wrong ETX"),
    ("B0 00 00 00 00 00 00 00 00 00 BF 0E", "checksum is 0x0E, expected 0x0F", "bad checksum"),
    ("B0 60 00 00 00 00 00 00 00 00 BF 6F", "address byte 0x60", "address past 96"),
    ("B0 00 08 00 00 00 00 00 00 00 BF 07", "bit 7 clear", "HIGH byte bit 3: value > 1023"),
    ("B0 00 00 80 00 00 00 00 00 00 BF 8F", "bit 7 clear", "LOW byte bit 7 set"),
]


@pytest.mark.parametrize(
    ("data", "message", "reason"), BAD_REPORTS, ids=[r for *_, r in BAD_REPORTS]
)
def test_unlawful_reports_are_refused(data: str, message: str, reason: str) -> None:
    with pytest.raises(FrameError) as info:
        PositionReport.from_bytes(bytes.fromhex(data))
    assert message in str(info.value), reason


@given(
    report=reports,
    pre=st.binary(max_size=30).filter(lambda b: 0xB0 not in b),
    post=st.binary(max_size=30),
    cut=st.integers(0, 80),
)
@settings(max_examples=200)
def test_position_reader_hunts_over_garbage_and_chunks(
    report: PositionReport, pre: bytes, post: bytes, cut: int
) -> None:
    # No STX in front, so nothing in front can start a rival candidate.
    data = pre + report.to_bytes() + post
    reader = PositionReader()
    items = [*reader.feed(data[:cut]), *reader.feed(data[cut:]), *reader.flush()]
    assert [i for i in items if isinstance(i, PositionReport)] == [report]
    junk = b"".join(i.data for i in items if isinstance(i, Garbage))
    assert junk == pre + post
    assert reader.frames * 12 + reader.skipped == len(data)


def test_position_reader_resyncs_after_a_lost_byte() -> None:
    good = PositionReport(5, 1023, 512, 3, 700).to_bytes()
    reader = PositionReader()
    items = reader.feed(good[:4] + good[5:] + good) + reader.flush()
    assert items == [Garbage(good[:4] + good[5:]), PositionReport(5, 1023, 512, 3, 700)]
