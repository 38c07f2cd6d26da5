"""The ``bbv`` command: thin wiring from argv to the layers below.

``main(argv) -> int`` parses, dispatches to a handler, and turns every known error
into one line on stderr with a non-zero exit (1 for errors, 2 for usage, 130 for an
interrupt). Each command group lives in its own module with a ``register(subparsers)``
function; handlers take the parsed namespace and return an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from scheduler import __version__
from scheduler.errors import BbvError

# Command groups, in the order ``bbv --help`` lists them, with the commands each adds.
# A command imports only its own group: ``bbv run`` need not load the tour previewer
# before it switches journaled relays off, and ``bbv frame`` answers at once.
_GROUPS: dict[str, tuple[str, ...]] = {
    "scheduler.cli.init": ("init",),
    "scheduler.cli.wire": ("frame", "decode"),
    "scheduler.cli.bus": ("send", "monitor", "replay"),
    "scheduler.cli.sim": ("simulate",),
    "scheduler.cli.tours": ("tour",),
    "scheduler.cli.schedule": ("schedule",),
    "scheduler.cli.store": ("db",),
    "scheduler.cli.log": ("log",),
    "scheduler.cli.engine": ("run", "control", "status", "pause", "resume", "event"),
    "scheduler.cli.completion": ("completion",),
}

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPT = 0, 1, 2, 130


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``bbv`` parser: every group, or only the one that adds ``command``."""
    parser = argparse.ArgumentParser(
        prog="bbv",
        description=(
            "Tours as code for BBV RS422 pan/tilt/zoom telemetry (RX457, RX557, StarCard). "
            "Addresses are 1-96; commands are words such as 'goto 3', 'move left speed=0x20', "
            "'wash on', 'stop'."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"bbv {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    wanted = [name for name, commands in _GROUPS.items() if command in commands]
    for name in wanted or _GROUPS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    # Ctrl-C may land anywhere: in an import, in YAML parsing deep in a library, in a
    # handler. One place turns it into one line and 130, whatever was running.
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("bbv: interrupted", file=sys.stderr)
        return EXIT_INTERRUPT


def _main(argv: Sequence[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["__complete"]:
        # The completion scripts' name lookup: kept out of the parser, so that neither
        # `bbv --help` nor the scripts' command lists show it.
        from scheduler.cli.completion import complete_names

        return complete_names(argv[1:])
    parser = build_parser(argv[0] if argv else None)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0) if isinstance(exit_.code, int) else EXIT_USAGE
    try:
        code: int = args.handler(args)
    except BbvError as err:
        print(f"bbv: error: {err}", file=sys.stderr)
        return EXIT_ERROR
    except BrokenPipeError:
        return EXIT_ERROR
    return code
