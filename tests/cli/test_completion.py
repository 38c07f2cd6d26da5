"""``bbv completion``: scripts from the parser, names from the database."""

from __future__ import annotations

import argparse
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from scheduler.cli import _GROUPS, build_parser, main
from scheduler.cli.completion import SHELLS, script

EVERY_COMMAND = sorted(command for commands in _GROUPS.values() for command in commands)
TOURS = Path(__file__).resolve().parents[2] / "tours"
EXAMPLE_CAMERAS = ["car-park", "gate", "pontoon", "quay", "workshop"]


@pytest.fixture(scope="module")
def scripts() -> dict[str, str]:
    return {shell: script(shell) for shell in SHELLS}


@pytest.fixture
def stored(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> str:
    """A SQLite URL holding the example site."""
    url = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    assert main(["tour", "apply", str(TOURS), "--db", url]) == 0
    capsys.readouterr()
    return url


@pytest.fixture
def bbv_on_path(tmp_path: Path) -> dict[str, str]:
    """An environment whose PATH has a `bbv` running this checkout's CLI."""
    bindir = tmp_path / "bin"
    bindir.mkdir()
    bbv = bindir / "bbv"
    bbv.write_text(
        f'#!/bin/sh\nexec "{sys.executable}" -c '
        "'import sys; from scheduler.cli import main; sys.exit(main())' \"$@\"\n"
    )
    bbv.chmod(0o755)
    env = {k: v for k, v in os.environ.items() if k != "BBV_DB"}
    env["PATH"] = f"{bindir}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[2])
    return env


@pytest.mark.parametrize("shell", SHELLS)
def test_every_script_names_every_command(scripts: dict[str, str], shell: str) -> None:
    text = scripts[shell]
    missing = [command for command in EVERY_COMMAND if command not in text]
    assert missing == []
    # The name lookup is the scripts' own plumbing, not a command to offer.
    assert "__complete" in text
    assert " __complete " not in _command_list(shell, text)


def _command_list(shell: str, text: str) -> str:
    """The line of a script that lists the top-level commands."""
    marker = {
        "bash": "_shtab_bbv_subparsers=(",
        "zsh": "_shtab_bbv_commands() {",
        "fish": "set -g _shtab_bbv_commands ",
    }[shell]
    start = text.index(marker)
    return " " + text[start : text.index("\n\n", start)].replace("\n", " ") + " "


def test_the_bash_script_lists_subcommands_and_flags(scripts: dict[str, str]) -> None:
    text = scripts["bash"]
    listed = text.split("_shtab_bbv_tour_subparsers=(")[1].split(")")[0].split()
    tour = _subcommands(build_parser("tour"))["tour"]
    assert sorted(listed) == sorted(_subcommands(tour))
    assert "--no-live" in text.split("_shtab_bbv_run_option_strings=(")[1].split(")")[0]


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise AssertionError(f"{parser.prog} has no subcommands")


def test_the_hidden_helper_is_in_no_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "completion" in out
    assert "init" in out
    assert "__complete" not in out


def test_a_bad_shell_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["completion", "tcsh"]) == 2
    assert "invalid choice: 'tcsh'" in capsys.readouterr().err


def test_the_command_prints_the_script(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["completion", "bash"]) == 0
    assert capsys.readouterr().out == script("bash")


# --- syntax ----------------------------------------------------------------------

_CHECKS = {
    "bash": ["bash", "-n"],
    "zsh": ["zsh", "-n"],
    "fish": ["fish", "--no-execute"],
}


@pytest.mark.parametrize("shell", SHELLS)
def test_the_script_parses_in_its_shell(
    scripts: dict[str, str], shell: str, tmp_path: Path
) -> None:
    if shutil.which(shell) is None:
        pytest.skip(f"{shell} is not installed on this machine")
    path = tmp_path / f"bbv.{shell}"
    path.write_text(scripts[shell])
    done = subprocess.run([*_CHECKS[shell], str(path)], capture_output=True, text=True, check=False)
    assert (done.returncode, done.stderr) == (0, "")


# --- what the scripts complete ---------------------------------------------------------


def _bash_complete(
    scripts: dict[str, str], tmp_path: Path, env: dict[str, str], *words: str
) -> list[str]:
    path = tmp_path / "bbv.bash"
    path.write_text(scripts["bash"])
    quoted = " ".join(f"'{word}'" for word in words)
    probe = (
        f"source '{path}'\n"
        f"COMP_WORDS=({quoted}); COMP_CWORD=$(( ${{#COMP_WORDS[@]}} - 1 ))\n"
        '_shtab_bbv; printf "%s\\n" "${COMPREPLY[@]}"\n'
    )
    done = subprocess.run(
        ["bash", "-c", probe], capture_output=True, text=True, env=env, check=True
    )
    return sorted(line for line in done.stdout.splitlines() if line)


def test_bash_completes_commands_and_flags(
    scripts: dict[str, str], tmp_path: Path, bbv_on_path: dict[str, str]
) -> None:
    assert _bash_complete(scripts, tmp_path, bbv_on_path, "bbv", "co") == [
        "completion",
        "control",
    ]
    assert _bash_complete(scripts, tmp_path, bbv_on_path, "bbv", "run", "--no-") == [
        "--no-api",
        "--no-home",
        "--no-live",
    ]


@pytest.mark.slow
def test_bash_completes_names_from_the_database(
    scripts: dict[str, str], tmp_path: Path, bbv_on_path: dict[str, str], stored: str
) -> None:
    env = {**bbv_on_path, "BBV_DB": stored}
    assert _bash_complete(scripts, tmp_path, env, "bbv", "control", "") == EXAMPLE_CAMERAS
    # --db on the line wins over the environment (none here).
    names = _bash_complete(
        scripts, tmp_path, bbv_on_path, "bbv", "tour", "show", "--db", stored, "night"
    )
    assert names == ["night-perimeter", "nightly-wash"]


@pytest.mark.slow
def test_fish_completes_names_from_the_database(
    scripts: dict[str, str], tmp_path: Path, bbv_on_path: dict[str, str], stored: str
) -> None:
    if shutil.which("fish") is None:
        pytest.skip("fish is not installed on this machine")
    path = tmp_path / "bbv.fish"
    path.write_text(scripts["fish"])
    probe = f"source '{path}'; complete -C 'bbv tour preview --db {stored} --camera '"
    # preview takes no --db: the lookup falls back to $BBV_DB, which says the same.
    env = {**bbv_on_path, "BBV_DB": stored}
    done = subprocess.run(
        ["fish", "--no-config", "-c", probe], capture_output=True, text=True, env=env, check=True
    )
    assert sorted(line.split("\t")[0] for line in done.stdout.splitlines()) == EXAMPLE_CAMERAS


# --- bbv __complete ---------------------------------------------------------------------


def test_the_helper_lists_cameras_and_definitions(
    stored: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["__complete", "cameras", "--db", stored]) == 0
    assert capsys.readouterr().out.split() == EXAMPLE_CAMERAS
    assert main(["__complete", "definitions", "--db", stored]) == 0
    names = capsys.readouterr().out.split()
    assert {"harbour-yard", "night-perimeter", "wiper-sweep"} <= set(names)


def test_the_helper_creates_no_database(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    missing = tmp_path / "none" / "bbv.sqlite"
    assert main(["__complete", "cameras", "--db", f"sqlite:///{missing}"]) == 0
    assert capsys.readouterr() == ("", "")
    assert not missing.parent.exists()
    # Nor the default one, nor its directory.
    monkeypatch.delenv("BBV_DB", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert main(["__complete", "definitions"]) == 0
    assert capsys.readouterr() == ("", "")
    assert sorted(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("argv", "code", "why"),
    [
        (["cameras", "--db", "nonsense"], 1, "not a URL"),
        (["tours"], 2, "not a kind it lists"),
        ([], 2, "no kind"),
    ],
)
def test_the_helper_fails_in_one_line(
    argv: list[str], code: int, why: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["__complete", *argv]) == code, why
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith(("bbv: error:", "bbv __complete: error:"))


def test_an_empty_file_is_an_error_not_a_new_schema(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    empty = tmp_path / "empty.sqlite"
    empty.write_bytes(b"")
    assert main(["__complete", "cameras", "--db", f"sqlite:///{empty}"]) == 1
    assert capsys.readouterr().err.count("\n") == 1
    # Opening it may write SQLite's header, never a table.
    with sqlite3.connect(empty) as connection:
        assert connection.execute("SELECT name FROM sqlite_master").fetchall() == []


def test_every_named_completion_lands_on_an_argument() -> None:
    # The rules go by dest: a renamed argument must not silently lose its completion.
    from scheduler.cli.completion import _attach, _completers

    parser = build_parser(None)
    _attach(parser, _completers())
    found = {
        (path, action.dest) for path, action in _actions(parser, ()) if hasattr(action, "complete")
    }
    assert {
        (("control",), "camera"),
        (("log",), "camera"),
        (("tour", "preview"), "camera"),
        (("tour", "show"), "name"),
        (("tour", "rollback"), "name"),
        (("init",), "dir"),
        (("run",), "tours"),
    } <= found
    # An option that happens to be called --name is no stored name.
    assert (("init",), "name") not in found


def _actions(
    parser: argparse.ArgumentParser, path: tuple[str, ...]
) -> list[tuple[tuple[str, ...], argparse.Action]]:
    out: list[tuple[tuple[str, ...], argparse.Action]] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                out += _actions(child, (*path, name))
        else:
            out.append((path, action))
    return out
