"""``bbv frame`` and ``bbv decode``, run in-process."""

from __future__ import annotations

import io
import json

import pytest

from scheduler.cli import main

GOTO_3 = "B0 00 00 07 00 03 BF 0B"
WASH_ON_96 = "B0 5F 00 09 00 03 BF 5A"
BOTH_WAYS_ERROR = "pan left and pan right are both set in one manual command"


class Cli:
    """Runs ``bbv`` in-process; returns (exit code, stdout, stderr)."""

    def __init__(self, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
        self._capsys, self._monkeypatch = capsys, monkeypatch

    def __call__(self, *argv: str, stdin: str | None = None) -> tuple[int, str, str]:
        if stdin is not None:
            self._monkeypatch.setattr("sys.stdin", io.StringIO(stdin))
        code = main(list(argv))
        out, err = self._capsys.readouterr()
        return code, out, err


@pytest.fixture
def bbv(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> Cli:
    return Cli(capsys, monkeypatch)


def test_frame_prints_exactly_the_issue_example(bbv: Cli) -> None:
    assert bbv("frame", "1", "goto", "3") == (0, GOTO_3 + "\n", "")


FRAMES = [
    (["96", "wash", "on"], WASH_ON_96, "the wash shortcut at the last address"),
    (["1", "aux", "lights", "off"], "B0 00 00 0B 00 01 BF 05", "a named aux, off"),
    (
        ["1", "move", "left", "down", "pan-speed=0x40", "tilt-speed=0x24"],
        "B0 00 00 14 40 24 BF 7F",
        "the StarCard debug example",
    ),
    (["1", "MOVE", "LEFT", "speed=0x10"], "B0 00 00 04 10 10 BF 0B", "case-blind; speed= both"),
    (["1", "tx1500", "4#"], "B0 00 00 0F 00 00 BF 00", "a keypad key as printed"),
    (["0x05", "stop"], "B0 04 00 00 00 00 BF 0B", "an address in hex"),
    (["01", "goto", "3"], GOTO_3, "an address with a leading zero is decimal"),
    (["010", "stop"], "B0 09 00 00 00 00 BF 06", "010 is address ten, not octal eight"),
    (["1", "goto", "03"], GOTO_3, "a preset with a leading zero"),
    (["1", "move", "left", "speed=010"], "B0 00 00 04 0A 0A BF 0B", "a speed with a leading zero"),
    (["1", "aux", "01", "on"], "B0 00 00 09 00 01 BF 07", "an aux number with a leading zero"),
    (["1", "patrol", "01"], "B0 00 00 07 00 61 BF 69", "a patrol with a leading zero"),
    (["1", "tx1500", "02#"], "B0 00 00 07 00 21 BF 29", "a keypad key with a leading zero"),
    (
        ["1", "move", "left", "speed=0x40"],
        "B0 00 00 04 40 3F BF 74",
        "pan at full speed: a still tilt's byte takes tilt's top 0x3F",
    ),
]


@pytest.mark.parametrize(("argv", "expected", "reason"), FRAMES, ids=[r for *_, r in FRAMES])
def test_frame_rows(bbv: Cli, argv: list[str], expected: str, reason: str) -> None:
    assert bbv("frame", *argv) == (0, expected + "\n", ""), reason


@pytest.mark.parametrize(
    "argv",
    [
        ["frame", "1", "goto", "3", "--json"],
        ["frame", "--json", "1", "goto", "3"],
        ["frame", "1", "--json", "goto", "3"],
    ],
    ids=["json last", "json first", "json between"],
)
def test_frame_json(bbv: Cli, argv: list[str]) -> None:
    code, out, err = bbv(*argv)
    assert (code, err) == (0, "")
    assert json.loads(out) == {"address": 1, "hex": GOTO_3, "kind": "goto", "command": "goto 3"}


def test_frame_report_position_warns_that_the_spec_only_proposes_it(
    bbv: Cli,
) -> None:
    code, out, err = bbv("frame", "1", "report-position")
    assert (code, out) == (0, "B0 00 00 03 00 63 BF 6F\n")
    assert "proposed" in err and err.count("\n") == 1


ERRORS = [
    (["frame", "97", "goto", "3"], "address must be 1-96, got 97", "address past 96"),
    (["frame", "0", "stop"], "address must be 1-96, got 0", "address 0"),
    (["frame", "one", "stop"], "address must be a decimal or 0x-hex number", "not a number"),
    (["frame", "1", "gotoo", "3"], "did you mean 'goto'?", "a typo gets a suggestion"),
    (["frame", "1", "tx1500", "1"], "no bytes in the BBV spec", "TX1500 1#"),
    (["frame", "1", "goto", "33"], "reserved by the spec for tx1500 2", "a special preset"),
    (["frame", "1", "goto", "1_0"], "preset must be a decimal or 0x-hex number", "no underscores"),
    (["frame", "1", "move", "left", "right"], "cannot be combined", "contradiction"),
    (
        ["frame", "1", "move", "left", "up", "speed=0x40"],
        "tilt speed must be 0-63, got 64",
        "0x40 is above tilt's range when tilt moves",
    ),
    (["frame", "1", "aux", "wash", "maybe"], "on or off", "aux state"),
    (["decode", "B0", "ZZ"], "not hex: 'ZZ'", "bad hex"),
    (["decode", "B0", "0", "0", "07"], "odd number of digits", "one-digit bytes are not guessed"),
    (
        ["decode", "00", "01"],
        "no frame or position answer found in the input (2 byte(s) skipped)",
        "no frame",
    ),
]


@pytest.mark.parametrize(("argv", "message", "reason"), ERRORS, ids=[r for *_, r in ERRORS])
def test_errors_are_one_line_exit_1_no_traceback(
    bbv: Cli, argv: list[str], message: str, reason: str
) -> None:
    code, _, err = bbv(*argv)
    assert code == 1, reason
    assert err.startswith("bbv: error: ") and err.count("\n") == 1, err
    assert message in err, reason
    assert "Traceback" not in err


def test_decode_arguments(bbv: Cli) -> None:
    code, out, err = bbv("decode", *GOTO_3.split())
    assert (code, out, err) == (0, f"{GOTO_3}  address 1: goto 3\n", "")


@pytest.mark.parametrize(
    "text",
    [
        GOTO_3,
        GOTO_3.replace(" ", ""),
        "0xB0,0x00,0x00,0x07,0x00,0x03,0xBF,0x0B",
        "b0000007\n0003bf0b",
    ],
    ids=["spaced", "unspaced", "0x and commas", "lower case over lines"],
)
def test_decode_stdin_in_the_usual_spellings(bbv: Cli, text: str) -> None:
    code, out, _ = bbv("decode", stdin=text + "\n")
    assert (code, out) == (0, f"{GOTO_3}  address 1: goto 3\n")


def test_decode_says_what_it_skipped_and_fails(bbv: Cli) -> None:
    stdin = f"FF 01 {GOTO_3} B0 00 {WASH_ON_96} 42"
    code, out, err = bbv("decode", stdin=stdin)
    assert out.splitlines() == [
        "skipped 2 byte(s): FF 01",
        f"{GOTO_3}  address 1: goto 3",
        "skipped 2 byte(s): B0 00 (a frame cut short: 2 of 8 bytes)",
        f"{WASH_ON_96}  address 96: aux wash on",
        "skipped 1 byte(s): 42",
    ]
    assert code == 1
    assert err == "bbv: error: 2 frame(s) found, 0 unlawful, 5 byte(s) skipped\n"


def test_decode_reports_unlawful_frames(bbv: Cli) -> None:
    both_ways = "B0 00 00 06 20 20 BF 09"
    code, out, err = bbv("decode", both_ways, GOTO_3)
    assert out.splitlines() == [
        f"{both_ways}  address 1: unlawful: {BOTH_WAYS_ERROR}",
        f"{GOTO_3}  address 1: goto 3",
    ]
    assert (code, err) == (1, "bbv: error: 2 frame(s) found, 1 unlawful, 0 byte(s) skipped\n")


def test_decode_unknown_additional_is_not_an_error(bbv: Cli) -> None:
    code, out, _ = bbv("decode", "B0 00 00 BF 00 00 BF B0")
    assert (code, out) == (0, "B0 00 00 BF 00 00 BF B0  address 1: unknown 00 BF 00 00\n")


def test_decode_json_lines(bbv: Cli) -> None:
    code, out, _ = bbv("decode", "--json", "FF", GOTO_3, "B0 00 00 06 20 20 BF 09")
    rows = [json.loads(line) for line in out.splitlines()]
    assert rows == [
        {"skipped": "FF", "bytes": 1},
        {"address": 1, "hex": GOTO_3, "kind": "goto", "command": "goto 3"},
        {
            "address": 1,
            "hex": "B0 00 00 06 20 20 BF 09",
            "error": BOTH_WAYS_ERROR,
        },
    ]
    assert code == 1


ANSWER_3 = "B0 02 05 58 05 7F 00 00 04 00 BF 2E"  # address 3: pan 728 tilt 767 zoom 0 focus 512
ANSWER_3_TEXT = f"{ANSWER_3}  address 3: position pan 728 tilt 767 zoom 0 focus 512"


def test_decode_a_position_answer(bbv: Cli) -> None:
    assert bbv("decode", *ANSWER_3.split()) == (0, ANSWER_3_TEXT + "\n", "")


def test_decode_a_position_answer_between_frames_and_garbage(bbv: Cli) -> None:
    code, out, err = bbv("decode", stdin=f"{GOTO_3} {ANSWER_3.replace(' ', '')} 42")
    assert out.splitlines() == [
        f"{GOTO_3}  address 1: goto 3",
        ANSWER_3_TEXT,
        "skipped 1 byte(s): 42",
    ]
    assert code == 1
    assert err == (
        "bbv: error: 1 frame(s) and 1 position answer(s) found, 0 unlawful, 1 byte(s) skipped\n"
    )


def test_decode_a_position_answer_json(bbv: Cli) -> None:
    code, out, _ = bbv("decode", "--json", ANSWER_3)
    assert code == 0
    assert json.loads(out) == {
        "address": 3,
        "hex": ANSWER_3,
        "kind": "position",
        "pan": 728,
        "tilt": 767,
        "zoom": 0,
        "focus": 512,
    }


def test_decode_a_position_answer_with_a_bad_checksum_says_so(bbv: Cli) -> None:
    bad = ANSWER_3[:-2] + "2F"
    code, out, err = bbv("decode", bad)
    assert code == 1
    assert out == (
        f"skipped 12 byte(s): {bad} (a REPORT POSITION answer, but checksum is 0x2F, "
        "expected 0x2E)\n"
    )
    assert "no frame or position answer found" in err


def test_decode_empty_stdin(bbv: Cli) -> None:
    code, out, err = bbv("decode", stdin="")
    assert (code, out) == (1, "")
    assert err == "bbv: error: no hex bytes given (as arguments or on stdin)\n"


def test_frame_output_decodes_back(bbv: Cli) -> None:
    _, out, _ = bbv("frame", "42", "patrol", "2")
    code, decoded, _ = bbv("decode", out)
    assert (code, decoded) == (0, f"{out.strip()}  address 42: patrol 2\n")


@pytest.mark.parametrize("group", ["frame", "decode"])
def test_help_teaches_with_examples(bbv: Cli, group: str) -> None:
    code, out, _ = bbv(group, "--help")
    assert code == 0
    assert "example" in out and GOTO_3.replace(" ", "") in out.replace(" ", "")


def test_decode_says_why_a_frame_like_run_was_skipped(bbv: Cli) -> None:
    bad_sum = "B0 00 00 07 00 03 BF 0C"  # goto 3 with 0x0C for its checksum 0x0B
    code, out, _ = bbv("decode", bad_sum)
    assert code == 1
    assert out == f"skipped 8 byte(s): {bad_sum} (checksum is 0x0C, expected 0x0B)\n"
    code, out, _ = bbv("decode", "--json", bad_sum)
    assert json.loads(out) == {
        "skipped": bad_sum,
        "bytes": 8,
        "why": "checksum is 0x0C, expected 0x0B",
    }
