"""WireReader: command frames and REPORT POSITION answers hunted in one stream.

The property compares it with ``reference_hunt``, a naive scan from the spec: at each
offset take 8 bytes if they are a lawful frame, else 12 if they are a lawful answer,
else pass over one byte.
"""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scheduler.errors import FrameError
from scheduler.protocol import Frame, Garbage, PositionReport, WireReader, explain

GOTO_3 = bytes.fromhex("B0 00 00 07 00 03 BF 0B")
# Address 3: pan 728 (0x05 0x58), tilt 767 (0x05 0x7F), zoom 0, focus 512 (0x04 0x00).
ANSWER_3 = bytes.fromhex("B0 02 05 58 05 7F 00 00 04 00 BF 2E")
SUM_IS_STX = bytes.fromhex("B0 00 00 BF 00 00 BF B0")  # a frame whose checksum is 0xB0

Item = bytes | Garbage


def reference_hunt(data: bytes) -> list[Item]:
    out: list[Item] = []
    junk = bytearray()
    i = 0
    while i < len(data):
        taken = None
        for length, parse in ((8, Frame.from_bytes), (12, PositionReport.from_bytes)):
            window = data[i : i + length]
            if len(window) == length:
                try:
                    parse(window)
                except FrameError:
                    continue
                taken = window
                break
        if taken is None:
            junk.append(data[i])
            i += 1
            continue
        if junk:
            out.append(Garbage(bytes(junk)))
            junk.clear()
        out.append(taken)
        i += len(taken)
    if junk:
        out.append(Garbage(bytes(junk)))
    return out


def normalise(items: list[Frame | PositionReport | Garbage]) -> list[Item]:
    """Frames and answers as bytes, adjacent garbage merged (chunk edges split it)."""
    out: list[Item] = []
    for item in items:
        if isinstance(item, Garbage):
            if out and isinstance(out[-1], Garbage):
                out[-1] = Garbage(out[-1].data + item.data)
            else:
                out.append(item)
        else:
            out.append(item.to_bytes())
    return out


def read_all(chunks: list[bytes]) -> tuple[WireReader, list[Frame | PositionReport | Garbage]]:
    reader = WireReader()
    items: list[Frame | PositionReport | Garbage] = []
    for chunk in chunks:
        items.extend(reader.feed(chunk))
    items.extend(reader.flush())
    return reader, items


# (hex, expected items as hex or ("skip", hex), why)
CASES: list[tuple[str, list[str], str]] = [
    (ANSWER_3.hex(), [ANSWER_3.hex()], "an answer alone"),
    (GOTO_3.hex() + ANSWER_3.hex(), [GOTO_3.hex(), ANSWER_3.hex()], "a frame then an answer"),
    (ANSWER_3.hex() + GOTO_3.hex(), [ANSWER_3.hex(), GOTO_3.hex()], "an answer then a frame"),
    ("ff" + ANSWER_3.hex() + "42", ["skip ff", ANSWER_3.hex(), "skip 42"], "garble around"),
    (ANSWER_3[:11].hex(), ["skip " + ANSWER_3[:11].hex()], "an answer cut short"),
    (
        ANSWER_3[:5].hex() + GOTO_3.hex(),
        ["skip " + ANSWER_3[:5].hex(), GOTO_3.hex()],
        "a frame inside a cut answer: its STX ends the answer's prefix",
    ),
    (
        ANSWER_3[:11].hex() + "2f",
        ["skip " + ANSWER_3[:11].hex() + "2f"],
        "an answer with a bad checksum is garbage",
    ),
    (SUM_IS_STX.hex() + ANSWER_3.hex(), [SUM_IS_STX.hex(), ANSWER_3.hex()], "checksum 0xB0"),
]


@pytest.mark.parametrize(("data", "expected", "why"), CASES, ids=[r[-1] for r in CASES])
def test_wire_reader_rows(data: str, expected: list[str], why: str) -> None:
    raw = bytes.fromhex(data)
    want: list[Item] = [
        Garbage(bytes.fromhex(e[5:])) if e.startswith("skip ") else bytes.fromhex(e)
        for e in expected
    ]
    for chunks in ([raw], [raw[i : i + 1] for i in range(len(raw))]):
        _, items = read_all(chunks)
        assert normalise(items) == want, why


def test_counts_frames_and_answers_apart() -> None:
    reader, _ = read_all([GOTO_3 + ANSWER_3 + ANSWER_3 + b"\x00"])
    assert (reader.frames, reader.reports, reader.skipped) == (1, 2, 1)


_pieces = st.one_of(
    st.just(GOTO_3),
    st.just(ANSWER_3),
    st.just(SUM_IS_STX),
    st.builds(
        lambda a, p, t: PositionReport(a, p, t, 0, 1023).to_bytes(),
        st.integers(1, 96),
        st.integers(0, 1023),
        st.integers(0, 1023),
    ),
    st.binary(max_size=6),
    st.sampled_from([b"\xb0", b"\xbf", b"\xb0\x02", ANSWER_3[:7], GOTO_3[:5]]),
)


@settings(max_examples=300)
@given(pieces=st.lists(_pieces, max_size=12), cuts=st.lists(st.integers(0, 200), max_size=6))
def test_any_mix_reads_as_the_reference_scan_in_any_chunks(
    pieces: list[bytes], cuts: list[int]
) -> None:
    data = b"".join(pieces)
    edges = sorted({c for c in cuts if c < len(data)} | {0, len(data)})
    chunks = [data[a:b] for a, b in itertools.pairwise(edges)]
    reader, items = read_all(chunks)
    assert normalise(items) == reference_hunt(data)
    assert reader.pending == 0
    assert reader.frames * 8 + reader.reports * 12 + reader.skipped == len(data)


def test_explain_names_an_answer_with_a_bad_checksum() -> None:
    bad = ANSWER_3[:11] + b"\x2f"
    assert explain(bad) == "a REPORT POSITION answer, but checksum is 0x2F, expected 0x2E"
