"""The words people type for commands, and the words printed for them.

``describe`` prints the canonical text of a command and ``parse_command`` reads it
back (``parse_command(describe(c).split()) == c`` for every command but one, below)::

    stop                                   goto 3 | save 3 | erase 3
    move left up pan-speed=0x20 tilt-speed=0x10
                                           (left right up down in out near far open close;
                                            speed=N sets both: pan 0x00-0x40, tilt 0x00-0x3F,
                                            tilt taking 0x3F for 0x40 when it does not move;
                                            numbers decimal or 0x hex, 010 is ten)
    aux 5 on | aux wash off | wash on      (lights = 1, wiper = 2, wash = 3)
    zoom-speed 0-3    autopan    patrol 1|2    menu    tx1500 2|3|4 (or 2#)    report-position
    unknown B3 B4 B5 B6                    (a lawful additional command the spec does not name;
                                            not go to / save / erase of a special preset)

Frames that go to, save or erase a special preset (33, 94, 95, 97, 98, 99) other than
as their named command decode as unknown and print so, but those words are refused
as input: the special presets are reached only through their names.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Callable, Sequence

from scheduler.errors import ProtocolError
from scheduler.protocol.commands import (
    DEFAULT_SPEED,
    OP_ERASE,
    OP_GOTO,
    OP_SAVE,
    PAN_SPEED_MAX,
    SPECIAL_PRESETS,
    TILT_SPEED_MAX,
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
)

_DIRECTIONS: dict[str, tuple[str, Pan | Tilt | Zoom | Focus | Iris]] = {
    "left": ("pan", Pan.LEFT),
    "right": ("pan", Pan.RIGHT),
    "up": ("tilt", Tilt.UP),
    "down": ("tilt", Tilt.DOWN),
    "in": ("zoom", Zoom.IN),
    "out": ("zoom", Zoom.OUT),
    "near": ("focus", Focus.NEAR),
    "far": ("focus", Focus.FAR),
    "open": ("iris", Iris.OPEN),
    "close": ("iris", Iris.CLOSE),
}
_WORD_OF = {value: word for word, (_, value) in _DIRECTIONS.items()}
_AUX_NAMES = {a.name.lower(): int(a) for a in Aux}


# Plain decimal or 0x hex only: int(text, 0) would also take "1_0", "0b11" and "0o7",
# and it refuses "010" (C's octal, which Python 3 dropped), where an operator means ten.
_NUMBER = re.compile(r"-?(?:0[xX](?P<hex>[0-9a-fA-F]+)|[0-9]+)")


def number(text: str, field: str) -> int:
    """A decimal or 0x-hex integer, or a ProtocolError naming the field.

    Leading zeros are decimal: ``010`` is ten, ``0x10`` sixteen.
    """
    match = _NUMBER.fullmatch(text)
    if match is None:
        raise ProtocolError(f"{field} must be a decimal or 0x-hex number, got {text!r}")
    return int(text, 16 if match["hex"] is not None else 10)


def describe(command: Command) -> str:
    """The canonical words for ``command``."""
    match command:
        case Move():
            words = ["move"]
            for axis in (command.pan, command.tilt, command.zoom, command.focus, command.iris):
                if axis is not None:
                    words.append(_WORD_OF[axis])
            words.append(f"pan-speed=0x{command.pan_speed:02X}")
            words.append(f"tilt-speed=0x{command.tilt_speed:02X}")
            return " ".join(words)
        case Stop():
            return "stop"
        case GotoPreset() | SavePreset() | ErasePreset():
            return f"{command.kind} {command.preset}"
        case AuxOn() | AuxOff():
            state = "on" if isinstance(command, AuxOn) else "off"
            name = Aux(command.aux).name.lower() if command.aux in set(Aux) else str(command.aux)
            return f"aux {name} {state}"
        case ZoomLensSpeed():
            return f"zoom-speed {command.speed}"
        case RunPatrol():
            return f"patrol {command.patrol}"
        case Tx1500Key():
            return f"tx1500 {command.key}"
        case UnknownAdditional():
            return "unknown " + " ".join(f"{b:02X}" for b in command.payload())
        case _:
            return command.kind


def parse_command(words: Sequence[str]) -> Command:
    """Read a command from words (see the module docstring for the grammar)."""
    if not words:
        raise ProtocolError("no command given; try: " + ", ".join(sorted(_PARSERS)))
    verb, args = words[0].lower(), [w.lower() for w in words[1:]]
    if verb in _AUX_NAMES:
        return _parse_aux([verb, *args])
    parser = _PARSERS.get(verb)
    if parser is None:
        hint = difflib.get_close_matches(verb, [*_PARSERS, *_AUX_NAMES], n=1)
        tip = f"; did you mean {hint[0]!r}?" if hint else f"; one of: {', '.join(sorted(_PARSERS))}"
        raise ProtocolError(f"unknown command {words[0]!r}{tip}")
    return parser(args)


def _expect(verb: str, args: list[str], count: int, usage: str) -> None:
    if len(args) != count:
        raise ProtocolError(f"{verb} takes {usage}, got {' '.join(args) or 'nothing'}")


def _parse_move(args: list[str]) -> Move:
    axes: dict[str, Pan | Tilt | Zoom | Focus | Iris] = {}
    speeds = {"pan-speed": DEFAULT_SPEED, "tilt-speed": DEFAULT_SPEED}
    tilt_from_speed = False  # the tilt byte was last set by speed=, not tilt-speed=
    for word in args:
        if "=" in word:
            key, _, text = word.partition("=")
            keys = ["pan-speed", "tilt-speed"] if key == "speed" else [key]
            if any(k not in speeds for k in keys):
                raise ProtocolError(f"move knows pan-speed=, tilt-speed= and speed=, not {key}=")
            for k in keys:
                speeds[k] = number(text, k)
            if "tilt-speed" in keys:
                tilt_from_speed = key == "speed"
            continue
        if word not in _DIRECTIONS:
            hint = difflib.get_close_matches(word, list(_DIRECTIONS), n=1)
            tip = f"; did you mean {hint[0]!r}?" if hint else ""
            raise ProtocolError(f"unknown direction {word!r}{tip}")
        axis, value = _DIRECTIONS[word]
        if axis in axes and axes[axis] != value:
            raise ProtocolError(f"{_WORD_OF[axes[axis]]} and {word} cannot be combined")
        axes[axis] = value
    if not axes:
        raise ProtocolError("move needs a direction: " + " ".join(_DIRECTIONS))
    # The spec gives pan 0x00-0x40 but tilt 0x00-0x3F: "move left speed=0x40" is pan at
    # full speed, and must not fail on the tilt byte, which a receiver ignores while tilt
    # does not move; that byte then takes tilt's top. A moving axis is checked as typed.
    tilt_speed = speeds["tilt-speed"]
    if tilt_from_speed and "tilt" not in axes and TILT_SPEED_MAX < tilt_speed <= PAN_SPEED_MAX:
        speeds["tilt-speed"] = TILT_SPEED_MAX
    return Move(
        pan=axes.get("pan"),  # type: ignore[arg-type]
        tilt=axes.get("tilt"),  # type: ignore[arg-type]
        zoom=axes.get("zoom"),  # type: ignore[arg-type]
        focus=axes.get("focus"),  # type: ignore[arg-type]
        iris=axes.get("iris"),  # type: ignore[arg-type]
        pan_speed=speeds["pan-speed"],
        tilt_speed=speeds["tilt-speed"],
    )


def _parse_aux(args: list[str]) -> Command:
    # "aux 3 on", "aux wash on", or the shortcut "wash on" (args[0] is then the name).
    if args and args[0] == "aux":
        args = args[1:]
    _expect("aux", args, 2, "an output (1-8, lights, wiper, wash) and on/off")
    which, state = args
    aux = _AUX_NAMES[which] if which in _AUX_NAMES else number(which, "aux")
    if state not in ("on", "off"):
        raise ProtocolError(f"aux state must be on or off, got {state!r}")
    return AuxOn(aux) if state == "on" else AuxOff(aux)


def _one_number(
    verb: str, field: str, build: Callable[[int], Command], suffix: str = ""
) -> Callable[[list[str]], Command]:
    # ``suffix`` lets a key be typed as printed on the keypad ("tx1500 2#").
    def parse(args: list[str]) -> Command:
        _expect(verb, args, 1, f"one {field}")
        text = args[0].removesuffix(suffix) if suffix else args[0]
        return build(number(text, field))

    return parse


def _no_args(verb: str, build: Callable[[], Command]) -> Callable[[list[str]], Command]:
    def parse(args: list[str]) -> Command:
        _expect(verb, args, 0, "no arguments")
        return build()

    return parse


def _parse_unknown(args: list[str]) -> Command:
    _expect("unknown", args, 4, "four hex bytes B3 B4 B5 B6")
    b3, b4, b5, b6 = (number(a if a.startswith("0x") else "0x" + a, "byte") for a in args)
    command = UnknownAdditional(b3, b4, b5, b6)
    verb = reserved_preset_verb(command)
    if verb is not None:
        # Raw bytes must not reach the special presets by the back door (save 33, say).
        raise ProtocolError(
            f"unknown {b3:02X} {b4:02X} {b5:02X} {b6:02X} would {verb} preset {b6}, "
            f"which is reserved by the spec for {SPECIAL_PRESETS[b6]}"
        )
    return command


def reserved_preset_verb(command: UnknownAdditional) -> str | None:
    """'go to', 'save' or 'erase' when the bytes act on a special preset, else None."""
    b3, b4, b5, b6 = command.payload()
    if b3 or b5 or b6 not in SPECIAL_PRESETS:
        return None
    return {OP_GOTO: "go to", OP_SAVE: "save", OP_ERASE: "erase"}.get(b4)


_PARSERS: dict[str, Callable[[list[str]], Command]] = {
    "stop": _no_args("stop", Stop),
    "move": _parse_move,
    "goto": _one_number("goto", "preset", GotoPreset),
    "save": _one_number("save", "preset", SavePreset),
    "erase": _one_number("erase", "preset", ErasePreset),
    "aux": lambda args: _parse_aux(["aux", *args]),
    "zoom-speed": _one_number("zoom-speed", "zoom lens speed", ZoomLensSpeed),
    "autopan": _no_args("autopan", Autopan),
    "patrol": _one_number("patrol", "patrol", RunPatrol),
    "menu": _no_args("menu", DisplayMenu),
    "tx1500": _one_number("tx1500", "tx1500 key", Tx1500Key, suffix="#"),
    "report-position": _no_args("report-position", ReportPosition),
    "unknown": _parse_unknown,
}


_HEX_SEPARATORS = re.compile(r"[\s,]+")


def parse_hex(text: str) -> bytes:
    """Bytes from hex tokens (``B0 00 00 07``, ``0xB0,0x00``, ``B0000007``).

    Each token, optionally 0x-prefixed, holds whole bytes.
    """
    out = bytearray()
    for token in _HEX_SEPARATORS.split(text.strip()):
        if not token:
            continue
        digits = token[2:] if token[:2] in ("0x", "0X") else token
        # Pairing digits across spaces would turn "B0 0 0 07" into other bytes, silently.
        if len(digits) % 2:
            raise ProtocolError(f"hex token {token!r} has an odd number of digits")
        try:
            out.extend(bytes.fromhex(digits))
        except ValueError:
            raise ProtocolError(f"not hex: {token[:40]!r}") from None
    return bytes(out)
