"""Ctrl-C in any command: one line on stderr, exit 130, never a traceback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import NoReturn

import pytest

from scheduler.cli import EXIT_INTERRUPT, main

BOOT = "import sys; from scheduler.cli import main; sys.exit(main())"


def _interrupt(*args: object, **kwargs: object) -> NoReturn:
    raise KeyboardInterrupt


# (argv, the function Ctrl-C lands in, why)
CASES = [
    (["tour", "validate", "tours/"], "scheduler.cli.tours.load_paths", "reading tour files"),
    (["tour", "preview", "tours/"], "scheduler.cli.tours.load_paths", "compiling a preview"),
    (["schedule", "tours/"], "scheduler.cli.schedule.load_paths", "listing occurrences"),
    (["tour", "apply", "tours/"], "scheduler.tour.loader.load_paths", "storing tours"),
    (["frame", "1", "stop"], "scheduler.cli.wire.command_from_words", "a quick command too"),
]


@pytest.mark.parametrize(("argv", "target", "why"), CASES)
def test_ctrl_c_in_a_handler_is_one_line(
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    argv: list[str],
    target: str,
    why: str,
) -> None:
    monkeypatch.setattr(target, _interrupt, raising=True)
    assert main(argv) == EXIT_INTERRUPT, why
    assert capsys.readouterr().err == "bbv: interrupted\n", why


def test_ctrl_c_while_the_command_is_imported(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Before any handler runs: the group's import (pydantic, ruamel) takes the longest."""
    monkeypatch.setattr("scheduler.cli.importlib.import_module", _interrupt)
    assert main(["tour", "validate", "tours/"]) == EXIT_INTERRUPT
    assert capsys.readouterr().err == "bbv: interrupted\n"


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_sigint_to_a_real_validate_prints_no_traceback(tmp_path: Path) -> None:
    site = Path(__file__).resolve().parents[2] / "tours" / "site.yaml"
    (tmp_path / "site.yaml").write_text(site.read_text(encoding="utf-8"), encoding="utf-8")
    camera = _first_camera(site)
    for n in range(3000):
        (tmp_path / f"t{n:04}.yaml").write_text(
            f"tours:\n  t{n}:\n    cameras: [{camera}]\n"
            "    schedule: {window: {from: '22:00', to: '06:00'}}\n"
            "    steps: [{goto: 1, dwell: 10s}, {goto: 2, dwell: 10s}]\n",
            encoding="utf-8",
        )
    child = subprocess.Popen(
        [sys.executable, "-c", BOOT, "tour", "validate", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # Started: it has spent CPU on imports and files (its own clock, not a sleep).
        deadline = time.monotonic() + 60
        while _cpu_seconds(child.pid) < 0.5:
            assert child.poll() is None, "finished before it could be interrupted"
            assert time.monotonic() < deadline
            time.sleep(0.01)
        child.send_signal(signal.SIGINT)
        _, err = child.communicate(timeout=60)
    finally:
        child.kill()
    assert child.returncode == EXIT_INTERRUPT, err
    assert "Traceback" not in err
    assert err == "bbv: interrupted\n"


def _first_camera(site: Path) -> str:
    from scheduler.tour.loader import load_paths

    return next(iter(load_paths([str(site)]).site.cameras))
