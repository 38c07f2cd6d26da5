"""The ``bbv`` entry point: command groups load on demand and errors are one line."""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys

import pytest

from scheduler.cli import _GROUPS, build_parser, main


def _commands(parser: argparse.ArgumentParser) -> set[str]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return set(action.choices)
    raise AssertionError("bbv has no subcommands")


@pytest.mark.parametrize("module", sorted(_GROUPS))
def test_each_group_adds_exactly_the_commands_the_map_names(module: str) -> None:
    # The map lets `bbv run` import one group; a command missing from it would be
    # unreachable except through `bbv --help`.
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    importlib.import_module(module).register(sub)
    assert set(sub.choices) == set(_GROUPS[module])


def test_a_known_command_builds_only_its_group() -> None:
    assert _commands(build_parser("run")) == {
        "run",
        "control",
        "status",
        "pause",
        "resume",
        "event",
    }
    assert _commands(build_parser("frame")) == {"frame", "decode"}


def test_help_and_unknown_words_list_every_command() -> None:
    every = {command for commands in _GROUPS.values() for command in commands}
    assert _commands(build_parser(None)) == every
    assert _commands(build_parser("frmae")) == every


def test_a_mistyped_command_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["frmae", "1", "stop"]) == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'frmae'" in err
    assert "frame" in err


def test_the_wire_commands_do_not_load_the_engine_or_the_store() -> None:
    probe = (
        "import sys; from scheduler.cli import main; main(['frame', '1', 'goto', '3']); "
        "print(sorted(m for m in sys.modules if m.startswith(('scheduler.engine', "
        "'scheduler.store', 'alembic'))))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True
    ).stdout
    assert out.splitlines() == ["B0 00 00 07 00 03 BF 0B", "[]"]
