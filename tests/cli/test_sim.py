"""``bbv simulate``: in-process for arguments and output, as a real process over a
pty and over TCP for the whole path (marked slow, bounded to a few seconds)."""

from __future__ import annotations

import json
import os
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import IO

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
        (["--port", "pty", "--duration=-1s"], "--duration '-1s' must not be", "negative"),
        (["--port", "pty", "--duration", "soon"], "'soon' is not a duration", "not a duration"),
        (["--port", "pty", "--duration", "30"], "'30' has no unit; write 30s", "bare number"),
        (["--port", "pty", "--tap", "pty"], "--tap 'pty': expected tcp://HOST:PORT", "tap form"),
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
    code, out, _ = run(capsys, "--port", "tcp://127.0.0.1:0", "--duration", "0s")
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
    argv = ["--port", "pty", "--addresses", "1-8,12", "--json", "--duration", "0s"]
    code, out, _ = run(capsys, *argv)
    assert code == 0
    listening, stopped = (json.loads(line) for line in out.splitlines())
    assert listening["event"] == "listening"
    assert listening["url"] == listening["port"] and listening["url"].startswith("/dev/")
    assert (listening["addresses"], listening["receivers"]) == ("1-8,12", 9)
    assert stopped["event"] == "stopped" and stopped["frames"] == 0
    assert signal.getsignal(signal.SIGINT) is before, "signal handlers are put back"


def test_the_tap_is_announced_in_text_and_json(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--port", "pty", "--addresses", "1-4", "--tap", "tcp://127.0.0.1:0"]
    code, out, _ = run(capsys, *argv, "--duration", "0s")
    assert code == 0
    first, last = out.splitlines()
    match = re.fullmatch(
        r"simulating 4 receivers \(1-4\) on /dev/\S+; tap on tcp://127\.0\.0\.1:(\d+) "
        r"\(bbv monitor --port tcp://127\.0\.0\.1:(\d+)\)",
        first,
    )
    assert match and match[1] == match[2] and int(match[1]) > 0
    assert last.endswith("; tap: 0 client(s), 0 dropped for falling behind")
    code, out, _ = run(capsys, *argv, "--json", "--duration", "0s")
    listening, stopped = (json.loads(line) for line in out.splitlines())
    assert listening["tap"].startswith("tcp://127.0.0.1:")
    assert listening["tap_url"] == "socket://" + listening["tap"].removeprefix("tcp://")
    assert (stopped["tap_clients"], stopped["tap_dropped"]) == (0, 0)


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
    sim = Simulator("--port", "pty", "--duration", "0.3s")
    simulators.append(sim)
    assert sim.line().startswith("simulating 96 receivers (1-96) on /dev/")
    code = sim.proc.wait(timeout=_DEADLINE_S)
    assert code == 0
    assert sim.line().startswith("stopped after 0.3 s")


class Watcher:
    """``bbv monitor`` (or any bbv command) in a child process; its stdout and stderr
    lines are collected as they come, and waits end on a new line, not on a poll."""

    def __init__(self, *argv: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _BOOT, *argv],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.out: list[str] = []
        self.err: list[str] = []
        self._arrived = threading.Condition()
        assert self.proc.stdout is not None and self.proc.stderr is not None
        self._readers = [
            threading.Thread(target=self._read, args=(pipe, into), daemon=True)
            for pipe, into in ((self.proc.stdout, self.out), (self.proc.stderr, self.err))
        ]
        for reader in self._readers:
            reader.start()

    def _read(self, pipe: IO[str], into: list[str]) -> None:
        for line in pipe:
            with self._arrived:
                into.append(line.rstrip("\n"))
                self._arrived.notify_all()

    def wait(self, lines: list[str], fragment: str) -> str:
        with self._arrived:
            self._arrived.wait_for(lambda: any(fragment in line for line in lines), _DEADLINE_S)
            found = next((line for line in lines if fragment in line), None)
        assert found is not None, f"no {fragment!r}; out {self.out}, err {self.err}"
        return found

    def stop(self, signum: int) -> int:
        self.proc.send_signal(signum)
        code = self.proc.wait(timeout=_DEADLINE_S)
        for reader in self._readers:
            reader.join(_DEADLINE_S)
        return code

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=_DEADLINE_S)


@pytest.fixture
def watchers() -> Iterator[list[Watcher]]:
    started: list[Watcher] = []
    yield started
    for watcher in started:
        watcher.kill()


@pytest.mark.slow
def test_two_monitors_on_the_tap_see_what_send_puts_on_the_line(
    simulators: list[Simulator], watchers: list[Watcher]
) -> None:
    sim = Simulator(
        "--port", "pty", "--addresses", "1-4", "--tap", "tcp://127.0.0.1:0", "--trace", "--json"
    )
    simulators.append(sim)
    listening = json.loads(sim.line())
    device, tap = listening["url"], listening["tap"]
    host, port = tap.removeprefix("tcp://").rsplit(":", 1)
    # A tap client that never reads, there first: it must hold up neither the
    # monitors nor the line.
    stalled = socket.socket()
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stalled.connect((host, int(port)))
    try:
        monitors = [
            Watcher("monitor", "--port", tap, "--json"),
            Watcher("monitor", "--port", listening["tap_url"]),
        ]
        watchers.extend(monitors)
        for monitor in monitors:
            monitor.wait(monitor.err, "listening")
        # Accepted by the simulator, so the frame below reaches all three.
        notes = [json.loads(sim.line())["text"] for _ in range(3)]
        assert [note.endswith(f"({n} on the tap)") for n, note in enumerate(notes, 1)] == [True] * 3
        sender = Watcher("send", "--port", device, "3", "goto", "5")
        watchers.append(sender)
        assert sender.proc.wait(timeout=_DEADLINE_S) == 0, sender.err
        event = json.loads(sim.line())
        assert (event["event"], event["address"], event["command"]) == ("ignored", 3, "goto 5")
        as_json = json.loads(monitors[0].wait(monitors[0].out, '"goto 5"'))
        as_text = monitors[1].wait(monitors[1].out, "address 3: goto 5")
        codes = [monitor.stop(signal.SIGINT) for monitor in monitors]
    finally:
        stalled.close()
    assert as_json["hex"] == event["hex"] and as_text.split("  ")[1] == event["hex"]
    assert codes == [0, 0], "Ctrl-C is how a monitor ends"
    summary = json.loads(monitors[0].err[-1])
    assert (summary["frames"], summary["addresses"]) == (1, {"3": {"goto": 1}})
    assert monitors[1].err[-1].startswith(f"bbv: watched {listening['tap_url']} for ")
    assert "1 frame(s) (address 3: 1 goto), 0 garbage byte(s)" in monitors[1].err[-1]
    code, rest = sim.stop(signal.SIGTERM)
    assert code == 0
    stopped = json.loads(rest[-1])
    assert (stopped["frames"], stopped["tap_clients"], stopped["tap_dropped"]) == (1, 3, 0)
