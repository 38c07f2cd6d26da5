"""Every flag that takes a duration reads the one grammar and says the one message.

Each row runs a real command in-process; the first call after the flag is read is
replaced by one that raises :class:`Reached`, so a flag that took its value ends with
"reached" and one that refused it ends with its own message, before any port, database
or file is touched.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, NoReturn

import pytest

from scheduler.cli import main
from scheduler.engine.controlargs import parse_seconds
from scheduler.errors import BbvError, ControlError
from scheduler.tour.duration import DURATION_HELP, parse_duration


class Reached(BbvError):
    """The command got past its duration flags."""


def _reach(*args: object, **kwargs: object) -> NoReturn:
    raise Reached("reached")


class _Client:
    """A control API client that goes no further than being asked."""

    control = hold = release = staticmethod(_reach)


Patch = Callable[[pytest.MonkeyPatch], None]


class Flag(NamedTuple):
    argv: list[str]  # with {} where the duration goes
    flag: str
    patch: Patch  # what stops the command once its flags are read
    why: str
    longest: str | None = None  # in days; None: no limit
    zero: bool = False  # whether 0s is a length here

    @property
    def name(self) -> str:
        return f"{self.argv[0]} {self.flag}"


def _patch(target: str, name: str, value: Any = _reach) -> Patch:
    def apply(monkeypatch: pytest.MonkeyPatch) -> None:
        monkeypatch.setattr(f"{target}.{name}", value)

    return apply


FLAGS = [
    Flag(
        ["control", "gate", "move", "left", "--for={}"],
        "--for",
        _patch("scheduler.cli.engine", "client_of", lambda args: _Client()),
        "a manual move",
        "7d",
    ),
    Flag(
        ["control", "gate", "hold", "--for={}"],
        "--for",
        _patch("scheduler.cli.engine", "client_of", lambda args: _Client()),
        "a hold",
        "7d",
    ),
    Flag(
        ["run", "--no-api", "--duration={}"],
        "--duration",
        _patch("scheduler.engine.daemon", "run_engine"),
        "the engine stops by itself",
        "7d",
    ),
    Flag(
        ["run", "--no-api", "--poll={}"],
        "--poll",
        _patch("scheduler.engine.daemon", "run_engine"),
        "how often the engine looks for changes",
        "7d",
    ),
    Flag(
        ["run", "--no-api", "--misfire-grace={}"],
        "--misfire-grace",
        _patch("scheduler.engine.daemon", "run_engine"),
        "a missed job's grace",
        "7d",
    ),
    Flag(
        ["tour", "preview", "tours/", "--for={}"],
        "--for",
        _patch("scheduler.cli.tours", "load_paths"),
        "the length of a preview",
        "31d",
    ),
    Flag(
        ["tour", "validate", "tours/", "--horizon={}"],
        "--horizon",
        _patch("scheduler.cli.tours", "load_paths"),
        "how far the calendar checks look",
        "366d",
    ),
    Flag(
        ["log", "--since={}"],
        "--since",
        _patch("scheduler.store", "open_database"),
        "how far back the log goes",
        "366d",
    ),
    Flag(
        ["simulate", "--port", "pty", "--duration={}"],
        "--duration",
        _patch("scheduler.cli.sim", "SimLine"),
        "the simulator stops by itself",
        zero=True,
    ),
    Flag(
        ["monitor", "--port", "loop://", "--duration={}"],
        "--duration",
        _patch("scheduler.cli.bus", "_monitor_url"),
        "a monitor stops by itself",
    ),
    Flag(
        ["send", "--port", "loop://", "--timeout={}", "1", "stop"],
        "--timeout",
        _patch("scheduler.cli.bus", "BusArbiter"),
        "the wait for the wire",
    ),
    Flag(
        ["send", "--port", "loop://", "--answer-timeout={}", "1", "stop"],
        "--answer-timeout",
        _patch("scheduler.cli.bus", "BusArbiter"),
        "the wait for a position report",
    ),
]
IDS = [f"{flag.name}: {flag.why}" for flag in FLAGS]

# Forms every flag takes, whatever its limit (the smallest upper limit is 7 days).
TAKEN = ["500ms", "10s", "1.5s", "2m", "1m30s", "1h30m", "1d", "1H 30M"]


def _run(capsys: pytest.CaptureFixture[str], flag: Flag, value: str) -> tuple[int, str]:
    capsys.readouterr()
    code = main([word.replace("{}", value) for word in flag.argv])
    return code, capsys.readouterr().err


REACHED = (1, "bbv: error: reached\n")


@pytest.fixture(params=FLAGS, ids=IDS)
def flag(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> Flag:
    chosen: Flag = request.param
    chosen.patch(monkeypatch)
    return chosen


@pytest.mark.parametrize("value", TAKEN)
def test_every_flag_takes_the_grammar(
    capsys: pytest.CaptureFixture[str], flag: Flag, value: str
) -> None:
    assert _run(capsys, flag, value) == REACHED, flag.why


# (what is written, the message after "bbv: error: FLAG", why it is refused)
REFUSED = [
    ("12", f"'12' has no unit; write 12s, or {DURATION_HELP}", "a bare number is refused"),
    ("1.5", f"'1.5' has no unit; write 1.5s, or {DURATION_HELP}", "decimals need a unit too"),
    ("soon", f"'soon' is not a duration; {DURATION_HELP}", "not a duration at all"),
    ("2s1m", f"'2s1m' is not a duration; {DURATION_HELP}", "units largest first"),
    ("-5s", "'-5s' must not be negative", "no duration counts backwards"),
]


@pytest.mark.parametrize(("value", "message", "reason"), REFUSED, ids=[r[2] for r in REFUSED])
def test_every_flag_refuses_with_the_one_message(
    capsys: pytest.CaptureFixture[str], flag: Flag, value: str, message: str, reason: str
) -> None:
    expected = (1, f"bbv: error: {flag.flag} {message}\n")
    assert _run(capsys, flag, value) == expected, (flag.why, reason)


def test_every_limit_is_worded_one_way(capsys: pytest.CaptureFixture[str], flag: Flag) -> None:
    zero = f"bbv: error: {flag.flag} '0s' must be longer than 0s\n"
    assert _run(capsys, flag, "0s") == (REACHED if flag.zero else (1, zero)), flag.why
    if flag.longest is None:
        assert _run(capsys, flag, "400d") == REACHED, flag.why
        return
    over = f"{int(flag.longest[:-1]) + 1}d"
    message = f"bbv: error: {flag.flag} {over!r} is longer than {flag.longest}\n"
    assert _run(capsys, flag, flag.longest) == REACHED, flag.why
    assert _run(capsys, flag, over) == (1, message), flag.why


# The control API's `for` is the same grammar, read by the same function.


@pytest.mark.parametrize("value", TAKEN)
def test_the_api_takes_the_grammar(value: str) -> None:
    assert parse_seconds(value) == parse_duration(value).total_seconds()


@pytest.mark.parametrize(("value", "message", "reason"), REFUSED, ids=[r[2] for r in REFUSED])
def test_the_api_refuses_with_the_one_message(value: str, message: str, reason: str) -> None:
    with pytest.raises(ControlError) as info:
        parse_seconds(value)
    assert str(info.value) == f"for {message}", reason


def test_the_api_refuses_a_json_number_as_the_flags_refuse_a_bare_one() -> None:
    with pytest.raises(ControlError, match=r"^for 10 has no unit; write 10s, or write a"):
        parse_seconds(10)
    with pytest.raises(ControlError, match=r"^for '8d' is longer than 7d$"):
        parse_seconds("8d")
