"""``bbv simulate``: in-process for arguments and output, as a real process over a
pty and over TCP for the whole path (marked slow, bounded to a few seconds)."""

from __future__ import annotations

import json
import os
import re
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest
import serial

from scheduler.cli import main
from scheduler.protocol import (
    Move,
    Pan,
    PositionReport,
    ReportPosition,
    SavePreset,
    Stop,
    encode,
)


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(["simulate", *argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(
    ("argv", "fragment", "why"),
    [
        (["--port", "pty", "--addresses", "0-3"], "address must be 1-96, got 0", "range"),
        (["--port", "pty", "--addresses", "1,,2"], "empty item", "syntax"),
        (["--port", "tty"], "expected 'pty' or tcp://HOST:PORT", "unknown port form"),
        (["--port", "pty", "--duration", "-1"], "--duration must be 0 or more", "negative"),
        (["--port", "pty", "--duration", "soon"], "number of seconds", "not a number"),
    ],
)
def test_bad_arguments_are_one_line_errors(
    capsys: pytest.CaptureFixture[str], argv: list[str], fragment: str, why: str
) -> None:
    code, out, err = run(capsys, *argv)
    assert code == 1, why
    assert err.startswith("bbv: error: ") and fragment in err, why
    assert err.count("\n") == 1 and out == ""


def test_port_is_required(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(capsys)
    assert code == 2 and "--port" in err


def test_help_teaches_with_examples(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "--help")
    assert code == 0
    assert "bbv simulate --port pty --trace" in out and "socket://" in out


def test_tcp_zero_picks_a_free_port_and_says_how_to_open_it(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code, out, _ = run(capsys, "--port", "tcp://127.0.0.1:0", "--duration", "0")
    assert code == 0
    first, last = out.splitlines()
    match = re.fullmatch(
        r"simulating 96 receivers \(1-96\) on tcp://127\.0\.0\.1:(\d+) "
        r"\(open socket://127\.0\.0\.1:(\d+)\)",
        first,
    )
    assert match and match[1] == match[2] and int(match[1]) > 0
    assert last.startswith("stopped after 0.0 s: 0 frame(s)")


def test_pty_announces_the_device_as_json(capsys: pytest.CaptureFixture[str]) -> None:
    before = signal.getsignal(signal.SIGINT)
    argv = ["--port", "pty", "--addresses", "1-8,12", "--json", "--duration", "0"]
    code, out, _ = run(capsys, *argv)
    assert code == 0
    listening, stopped = (json.loads(line) for line in out.splitlines())
    assert listening["event"] == "listening"
    assert listening["url"] == listening["port"] and listening["url"].startswith("/dev/")
    assert (listening["addresses"], listening["receivers"]) == ("1-8,12", 9)
    assert stopped["event"] == "stopped" and stopped["frames"] == 0
    assert signal.getsignal(signal.SIGINT) is before, "signal handlers are put back"


# -- as a real process ----------------------------------------------------------

_BOOT = "import sys; from scheduler.cli import main; sys.exit(main(sys.argv[1:]))"
_DEADLINE_S = 10.0


class Simulator:
    """``bbv simulate`` in a child process, with line-by-line reads that time out."""

    def __init__(self, *argv: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _BOOT, "simulate", *argv],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        self._buffer = b""

    def line(self) -> str:
        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        deadline = time.monotonic() + _DEADLINE_S
        while b"\n" not in self._buffer:
            left = deadline - time.monotonic()
            assert left > 0, f"no line from bbv simulate; so far {self._buffer!r}"
            ready, _, _ = select.select([fd], [], [], left)
            if ready:
                chunk = os.read(fd, 4096)
                assert chunk, f"bbv simulate ended; stderr: {self.stderr()}"
                self._buffer += chunk
        text, _, self._buffer = self._buffer.partition(b"\n")
        return text.decode()

    def stop(self, signum: int) -> tuple[int, list[str]]:
        self.proc.send_signal(signum)
        out, _ = self.proc.communicate(timeout=_DEADLINE_S)
        rest = (self._buffer + out).decode().splitlines()
        return self.proc.returncode, rest

    def stderr(self) -> str:
        assert self.proc.stderr is not None
        return self.proc.stderr.read().decode() if self.proc.poll() is not None else ""

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=_DEADLINE_S)


@pytest.fixture
def simulators() -> Iterator[list[Simulator]]:
    started: list[Simulator] = []
    yield started
    for sim in started:
        sim.kill()


@pytest.mark.slow
def test_simulate_on_a_pty_traces_and_answers(simulators: list[Simulator]) -> None:
    sim = Simulator("--port", "pty", "--addresses", "1-8", "--trace")
    simulators.append(sim)
    device = re.fullmatch(r"simulating 8 receivers \(1-8\) on (/dev/\S+)", sim.line())
    assert device, "the first line names the device to open"
    port = serial.serial_for_url(device[1], timeout=5)
    try:
        port.write(encode(3, Move(pan=Pan.RIGHT, pan_speed=0x40)).to_bytes())
        port.write(encode(3, Stop()).to_bytes() + encode(3, ReportPosition()).to_bytes())
        port.write(encode(50, Stop()).to_bytes() + b"\x01\x02")
        answer = port.read(12)
    finally:
        port.close()
    report = PositionReport.from_bytes(answer)
    assert (report.address, report.tilt, report.zoom, report.focus) == (3, 767, 0, 512)
    lines = [sim.line() for _ in range(5)]
    code, rest = sim.stop(signal.SIGTERM)
    assert code == 0, "SIGTERM is a normal way to stop"
    stamp = r"\d\d:\d\d:\d\d\.\d{3}  "
    moving = r"#3   move right pan-speed=0x40 .*: moving: pan right 100\.0°/s"
    assert re.match(stamp + moving, lines[0])
    assert re.match(stamp + r"#3   stop: stopped at pan ", lines[1])
    assert re.match(stamp + rf"#3   report-position: answered pan {report.pan} tilt 767", lines[2])
    assert re.match(stamp + r"#50  stop: no receiver at this address", lines[3])
    assert re.match(stamp + r"---  skipped 2 byte\(s\): 01 02", lines[4])
    assert rest[-1].startswith("stopped after ")
    assert "4 frame(s): 3 delivered, 1 to no receiver" in rest[-1]


@pytest.mark.slow
def test_simulate_on_tcp_with_json_trace(simulators: list[Simulator]) -> None:
    sim = Simulator("--port", "tcp://127.0.0.1:0", "--addresses", "1-4", "--trace", "--json")
    simulators.append(sim)
    listening = json.loads(sim.line())
    assert listening["event"] == "listening" and listening["url"].startswith("socket://")
    port = serial.serial_for_url(listening["url"], timeout=5)
    try:
        port.write(encode(2, SavePreset(5)).to_bytes() + encode(2, ReportPosition()).to_bytes())
        answer = port.read(12)
    finally:
        port.close()
    events = [json.loads(sim.line()) for _ in range(4)]
    code, rest = sim.stop(signal.SIGINT)
    assert code == 0, "SIGINT stops it cleanly too"
    kinds = [(e["event"], e.get("address"), e.get("kind")) for e in events]
    assert kinds == [
        ("note", None, None),
        ("command", 2, "save"),
        ("report", 2, "report-position"),
        ("note", None, None),
    ]
    assert "client connected" in events[0]["text"] and "disconnected" in events[3]["text"]
    assert bytes.fromhex(events[2]["answer"]) == answer
    assert events[1]["hex"] == encode(2, SavePreset(5)).hex()
    stopped = json.loads(rest[-1])
    assert (stopped["event"], stopped["delivered"], stopped["reports"]) == ("stopped", 2, 1)


@pytest.mark.slow
def test_simulate_stops_by_itself_after_duration(simulators: list[Simulator]) -> None:
    sim = Simulator("--port", "pty", "--duration", "0.3")
    simulators.append(sim)
    assert sim.line().startswith("simulating 96 receivers (1-96) on /dev/")
    code = sim.proc.wait(timeout=_DEADLINE_S)
    assert code == 0
    assert sim.line().startswith("stopped after 0.3 s")
