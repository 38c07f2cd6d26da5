"""The frame hunter: partial frames, garbage, resynchronisation, arbitrary chunks.

The properties compare FrameReader with ``reference_hunt`` below, a deliberately
naive scan written from the spec alone: at each offset, take 8 bytes if they are a
lawful frame (STX, ETX at offset 6, XOR of all 8 bytes zero, address byte <= 0x5F),
else pass over one byte.
"""

from __future__ import annotations

import itertools
from functools import reduce
from operator import xor

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from scheduler.protocol import Frame, FrameReader, Garbage, explain

GOTO_3 = bytes.fromhex("B0 00 00 07 00 03 BF 0B")
STOP_96 = bytes.fromhex("B0 5F 00 00 00 00 BF 50")
SUM_IS_STX = bytes.fromhex("B0 00 00 BF 00 00 BF B0")  # checksum 0xB0 (hand-worked)
SUM_IS_ETX = bytes.fromhex("B0 01 00 B1 00 00 BF BF")  # checksum 0xBF (hand-worked)


def lawful(window: bytes) -> bool:
    return (
        len(window) == 8
        and window[0] == 0xB0
        and window[6] == 0xBF
        and window[1] <= 0x5F
        and reduce(xor, window, 0) == 0
    )


def reference_hunt(data: bytes) -> list[bytes | Garbage]:
    out: list[bytes | Garbage] = []
    junk = bytearray()
    i = 0
    while i < len(data):
        if lawful(data[i : i + 8]):
            if junk:
                out.append(Garbage(bytes(junk)))
                junk.clear()
            out.append(data[i : i + 8])
            i += 8
        else:
            junk.append(data[i])
            i += 1
    if junk:
        out.append(Garbage(bytes(junk)))
    return out


def normalise(items: list[Frame | Garbage]) -> list[bytes | Garbage]:
    """Frames as bytes, adjacent garbage merged (chunk edges may split it)."""
    out: list[bytes | Garbage] = []
    for item in items:
        if isinstance(item, Garbage):
            if out and isinstance(out[-1], Garbage):
                out[-1] = Garbage(out[-1].data + item.data)
            else:
                out.append(item)
        else:
            out.append(item.to_bytes())
    return out


def read_all(chunks: list[bytes]) -> tuple[FrameReader, list[Frame | Garbage]]:
    reader = FrameReader()
    items: list[Frame | Garbage] = []
    for chunk in chunks:
        items.extend(reader.feed(chunk))
    items.extend(reader.flush())
    return reader, items


def split(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({min(c, len(data)) for c in cuts})
    edges = [0, *points, len(data)]
    return [data[a:b] for a, b in itertools.pairwise(edges)]


# Bytes that matter to a hunter turn up far more often than by chance.
interesting = st.sampled_from([0xB0, 0xBF, 0x00, 0x07, 0x5F, 0x60, 0x0B])
noise = st.lists(st.one_of(interesting, st.integers(0, 255)), max_size=40).map(bytes)
frames = st.builds(
    lambda a, b3, b4, b5, b6: Frame(a, b3, b4, b5, b6).to_bytes(),
    st.integers(1, 96),
    *(st.integers(0, 255) for _ in range(4)),
)
streams = st.lists(st.one_of(frames, noise), max_size=12).map(b"".join)


# (stream, expected items, reason): frames as bytes, garbage as Garbage.
HUNT_VECTORS: list[tuple[bytes, list[bytes | Garbage], str]] = [
    (GOTO_3, [GOTO_3], "one clean frame"),
    (GOTO_3 + STOP_96, [GOTO_3, STOP_96], "two frames back to back"),
    (b"\x00\xff" + GOTO_3, [Garbage(b"\x00\xff"), GOTO_3], "garble in front"),
    (GOTO_3 + b"\x42", [GOTO_3, Garbage(b"\x42")], "garble after"),
    (GOTO_3[:5] + STOP_96, [Garbage(GOTO_3[:5]), STOP_96], "truncated frame, then a whole one"),
    (b"\xb0\xb0" + GOTO_3, [Garbage(b"\xb0\xb0"), GOTO_3], "stray STX bytes in front"),
    (GOTO_3[:7] + b"\x0c" + STOP_96, [Garbage(GOTO_3[:7] + b"\x0c"), STOP_96], "bad checksum"),
    (SUM_IS_STX + GOTO_3, [SUM_IS_STX, GOTO_3], "checksum 0xB0 does not start a frame"),
    (SUM_IS_ETX + GOTO_3, [SUM_IS_ETX, GOTO_3], "checksum 0xBF"),
    (
        SUM_IS_STX[1:] + GOTO_3,
        [Garbage(SUM_IS_STX[1:]), GOTO_3],
        "lost STX: the orphan checksum 0xB0 is a false start, resync one byte on",
    ),
    (
        SUM_IS_STX[:7] + GOTO_3,
        [SUM_IS_STX, Garbage(GOTO_3[1:])],
        "lost checksum 0xB0: the next STX completes a lawful frame, so the next frame "
        "is lost (the bytes allow no other reading; a receiver does the same)",
    ),
    (
        GOTO_3[:7] + STOP_96,
        [Garbage(GOTO_3[:7]), STOP_96],
        "lost checksum of a named command: the next STX cannot complete it (sum 0x0B)",
    ),
    (
        bytes.fromhex("B0 60 00 07 00 03 BF 6B") + GOTO_3,
        [Garbage(bytes.fromhex("B0 60 00 07 00 03 BF 6B")), GOTO_3],
        "address byte 0x60 is no frame",
    ),
    (b"", [], "nothing in, nothing out"),
]


@pytest.mark.parametrize(
    ("data", "expected", "reason"), HUNT_VECTORS, ids=[r for _, _, r in HUNT_VECTORS]
)
def test_hunt_vectors(data: bytes, expected: list[bytes | Garbage], reason: str) -> None:
    _, items = read_all([data])
    assert normalise(items) == expected, reason
    # Byte by byte, the same.
    _, items = read_all([data[i : i + 1] for i in range(len(data))])
    assert normalise(items) == expected, reason


def test_partial_frame_is_held_across_feeds() -> None:
    reader = FrameReader()
    assert reader.feed(GOTO_3[:3]) == []
    assert reader.pending == 3
    assert reader.feed(GOTO_3[3:]) == [Frame.from_bytes(GOTO_3)]
    assert reader.pending == 0


def test_flush_turns_a_held_partial_frame_into_garbage() -> None:
    reader = FrameReader()
    reader.feed(GOTO_3[:6])
    assert reader.flush() == [Garbage(GOTO_3[:6])]
    assert reader.pending == 0
    assert (reader.frames, reader.skipped) == (0, 6)


def test_garbage_without_stx_is_reported_at_once() -> None:
    reader = FrameReader()
    assert reader.feed(b"\x01\x02") == [Garbage(b"\x01\x02")]
    assert reader.pending == 0


@given(pre=noise, frame=frames, post=noise)
@settings(max_examples=300)
def test_garbage_around_a_frame_still_yields_it(pre: bytes, frame: bytes, post: bytes) -> None:
    data = pre + frame + post
    # Only when the noise does not itself hold (or overlap into) a lawful frame.
    assume(not any(lawful(data[i : i + 8]) for i in range(len(data)) if i != len(pre)))
    _, items = read_all([data])
    got = normalise(items)
    expected: list[bytes | Garbage] = [*([Garbage(pre)] if pre else []), frame]
    expected += [Garbage(post)] if post else []
    assert got == expected


@given(data=streams, cuts=st.lists(st.integers(0, 400), max_size=20))
@settings(max_examples=300)
def test_any_chunking_yields_the_same_frames(data: bytes, cuts: list[int]) -> None:
    _, whole = read_all([data])
    _, chunked = read_all(split(data, cuts))
    assert normalise(chunked) == normalise(whole)


@given(
    data=st.one_of(streams, st.binary(max_size=300)),
    cuts=st.lists(st.integers(0, 400), max_size=20),
)
@settings(max_examples=400)
def test_fuzz_reader_never_raises_and_accounts_for_every_byte(data: bytes, cuts: list[int]) -> None:
    reader = FrameReader()
    items: list[Frame | Garbage] = []
    fed = 0
    for chunk in split(data, cuts):
        items.extend(reader.feed(chunk))
        fed += len(chunk)
        assert reader.frames * 8 + reader.skipped + reader.pending == fed
        assert reader.pending < 8
    items.extend(reader.flush())
    assert reader.pending == 0
    assert reader.frames * 8 + reader.skipped == len(data)
    assert sum(len(i.data) for i in items if isinstance(i, Garbage)) == reader.skipped
    assert normalise(items) == reference_hunt(data)


@given(lead=st.lists(st.sampled_from([0xB0, 0xBF]), min_size=1, max_size=9).map(bytes))
def test_resync_after_runs_of_stx_and_etx_bytes(lead: bytes) -> None:
    _, items = read_all([lead + SUM_IS_STX + SUM_IS_ETX])
    assert [i for i in normalise(items) if isinstance(i, bytes)] == [SUM_IS_STX, SUM_IS_ETX]


# (skipped bytes, explanation, why)
EXPLAINED = [
    ("12 34 56", None, "no STX: plain noise"),
    ("B0 00 00 07", "a frame cut short: 4 of 8 bytes", "too short"),
    ("B0 00 00 07 00 03 BF 0C", "checksum is 0x0C, expected 0x0B", "bad checksum"),
    ("B0 00 00 07 00 03 BE 0B", "byte 7 must be ETX 0xBF, got 0xBE", "no ETX"),
    ("B0 60 00 07 00 03 BF 6B", "address byte 0x60 is above 0x5F (address 96)", "address 97"),
    (
        # Address 3: pan 728 (0x05 0x58), tilt 767 (0x05 0x7F), zoom 0, focus 512 (0x04 0x00).
        "B0 02 05 58 05 7F 00 00 04 00 BF 2E",
        "a REPORT POSITION answer from address 3: pan 728 tilt 767 zoom 0 focus 512",
        "an answer on the return pair",
    ),
]


@pytest.mark.parametrize(("data", "expected", "why"), EXPLAINED)
def test_explain_says_why_bytes_that_look_like_a_frame_are_none(
    data: str, expected: str | None, why: str
) -> None:
    assert explain(bytes.fromhex(data)) == expected, why


def test_a_position_answer_is_garbage_to_the_frame_reader_and_explained() -> None:
    answer = bytes.fromhex("B0 02 05 58 05 7F 00 00 04 00 BF 2E")
    reader = FrameReader()
    (item,) = reader.feed(answer) + reader.flush()
    assert isinstance(item, Garbage) and item.data == answer
    why = explain(item.data)
    assert why is not None and why.startswith("a REPORT POSITION answer from address 3")
