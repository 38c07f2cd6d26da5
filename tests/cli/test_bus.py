"""``bbv send``, ``bbv monitor`` and ``bbv replay``, run in-process on loop:// and ptys.

Those that open a port run the real arbiter on the system clock (a stop's repeat takes
100 ms): they are marked slow, and bounded.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from scheduler.bus.transport import open_transport
from scheduler.cli import main
from scheduler.protocol import GotoPreset
from scheduler.protocol.position import PositionReport
from scheduler.sim.line import SimLine, TraceEvent, reset_lines
from scheduler.sim.protocol_sim import Serial as SimSerial
from scheduler.sim.protocol_sim import install
from scheduler.sim.rfc2217 import Rfc2217Server

GOTO_3 = "B0 00 00 07 00 03 BF 0B"  # bbv frame 1 goto 3
STOP_1 = "B0 00 00 00 00 00 BF 0F"  # address 1, stop: 0x0F ^ 0x00
WASH_ON_96 = "B0 5F 00 09 00 03 BF 5A"
MISSING = "/dev/nonexistent-bbv-port"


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


@pytest.fixture
def pty() -> Iterator[tuple[int, str]]:
    master, slave = os.openpty()
    yield master, os.ttyname(slave)
    for fd in (slave, master):
        with contextlib.suppress(OSError):
            os.close(fd)


def read_all(fd: int, expected: int, limit: float = 3.0) -> bytes:
    """What the far side of a pty has received, once ``expected`` bytes are in."""
    data = bytearray()
    os.set_blocking(fd, False)
    deadline = time.monotonic() + limit
    while len(data) < expected and time.monotonic() < deadline:
        try:
            data.extend(os.read(fd, 4096))
        except BlockingIOError:
            time.sleep(0.005)
    return bytes(data)


# -- errors (no port is opened) -------------------------------------------------------

# (argv, message, why)
LOOP = ["--port", "loop://"]
REFUSED = [
    (["send", *LOOP, "0", "stop"], "address must be 1-96, got 0", "address 0"),
    (["send", *LOOP, "1", "goto", "99"], "preset", "special preset"),
    (["send", *LOOP, "--format", "9X1", "1", "stop"], "format must look like 8N1", "format"),
    (["send", *LOOP, "--baud", "7", "1", "stop"], "baud must be 50-4000000", "baud"),
    (["send", *LOOP, "--timeout", "0s", "1", "stop"], "--timeout '0s' must be longer", "timeout"),
    (["send", *LOOP, "--timeout", "5", "1", "stop"], "--timeout '5' has no unit", "bare"),
    (["monitor", *LOOP, "--count", "0"], "--count must be at least 1", "count"),
    (
        ["monitor", "--port", "sim://main"],
        "another process sees nothing; to watch simulated receivers, serve them with "
        "bbv simulate --tap",
        "a sim:// line is in its own process: the tap is the way to watch it",
    ),
    (["replay", *LOOP, "/nonexistent/line.txt"], "cannot read /nonexistent/line.txt", "no file"),
]


@pytest.mark.parametrize(("argv", "message", "why"), REFUSED)
def test_bad_input_is_one_line_and_exit_1(
    bbv: Cli, argv: list[str], message: str, why: str
) -> None:
    code, out, err = bbv(*argv)
    assert code == 1, why
    assert err.startswith("bbv: error: ") and message in err, why
    assert err.count("\n") == 1, why
    assert out == ""


def test_missing_port_names_it(bbv: Cli) -> None:
    code, _, err = bbv("send", "--port", MISSING, "1", "stop")
    assert (code, err) == (1, f"bbv: error: cannot open port {MISSING}: no such device\n")
    code, _, err = bbv("monitor", "--port", MISSING, "--count", "1")
    assert (code, err) == (1, f"bbv: error: cannot open port {MISSING}: no such device\n")


def test_replay_bad_line_names_file_and_line(bbv: Cli, tmp_path: Path) -> None:
    path = tmp_path / "line.txt"
    path.write_text(f"{GOTO_3}\n\nB0 00 00 07 00 03 BF 0C\n", encoding="utf-8")
    code, _, err = bbv("replay", "--port", MISSING, str(path))
    # The file is refused before any port is opened.
    assert (code, err) == (1, f"bbv: error: {path}:3: checksum is 0x0C, expected 0x0B\n")


def test_replay_timed_needs_time_stamps(bbv: Cli) -> None:
    code, _, err = bbv("replay", "--port", MISSING, "--timed", "-", stdin=f"{GOTO_3}\n")
    assert code == 1
    assert err == "bbv: error: <stdin>:1: no time stamp (--timed needs bbv monitor output)\n"


def test_replay_empty_file(bbv: Cli) -> None:
    code, _, err = bbv("replay", "--port", MISSING, "-", stdin="# nothing\n\n")
    assert (code, err) == (1, "bbv: error: <stdin>: no frames to replay\n")


def test_help_teaches(bbv: Cli) -> None:
    for command, example in (
        ("send", "bbv send --port /dev/ttyUSB0 1 goto 3"),
        ("monitor", "bbv monitor --port /dev/ttyUSB1"),
        ("replay", "bbv replay --port /dev/ttyUSB0 --timed line.txt"),
    ):
        code, out, _ = bbv(command, "--help")
        assert code == 0
        assert example in out
        assert "socket://" in out


# -- with a port -------------------------------------------------------------------------


@pytest.mark.slow
def test_send_prints_what_went_out(bbv: Cli) -> None:
    code, out, err = bbv("send", "--port", "loop://", "1", "goto", "3")
    assert (code, err) == (0, "")
    (line,) = out.splitlines()
    stamp, rest = line.split("  ", 1)
    assert rest == f"{GOTO_3}  address 1: goto 3"
    assert stamp.endswith("+00:00")


@pytest.mark.slow
def test_send_takes_an_address_with_a_leading_zero(bbv: Cli) -> None:
    code, out, err = bbv("send", "--port", "loop://", "01", "goto", "03")
    assert (code, err) == (0, "")
    assert out.splitlines()[0].split("  ", 1)[1] == f"{GOTO_3}  address 1: goto 3"


@pytest.mark.slow
def test_send_stop_waits_for_both_copies(bbv: Cli) -> None:
    code, out, _ = bbv("send", "--port", "loop://", "--json", "1", "stop")
    assert code == 0
    sent = [json.loads(line) for line in out.splitlines()]
    assert [(s["hex"], s["copy"], s["lane"]) for s in sent] == [
        (STOP_1, 1, "safety"),
        (STOP_1, 2, "safety"),
    ]


@pytest.mark.slow
def test_send_reaches_a_pty_and_warns_of_latched_motion(bbv: Cli, pty: tuple[int, str]) -> None:
    master, path = pty
    code, _, err = bbv("send", "--port", path, "--lane", "background", "96", "wash", "on")
    assert (code, err) == (0, "")
    assert read_all(master, 8) == bytes.fromhex(WASH_ON_96)
    code, _, err = bbv("send", "--port", path, "3", "move", "left")
    assert code == 0
    assert err == f"bbv: note: movement is latched; end it with: bbv send --port {path} 3 stop\n"


@pytest.mark.slow
def test_replay_sends_every_recorded_frame(bbv: Cli, tmp_path: Path, pty: tuple[int, str]) -> None:
    master, path = pty
    record = tmp_path / "line.jsonl"
    lines = [
        f"2026-03-01T22:00:00+00:00  {GOTO_3}  address 1: goto 3",
        '{"at": "2026-03-01T22:00:00.5+00:00", "skipped": "12 34"}',
        f'{{"at": "2026-03-01T22:00:01+00:00", "hex": "{STOP_1}"}}',
        WASH_ON_96,
    ]
    record.write_text("\n".join(lines) + "\n", encoding="utf-8")
    code, out, err = bbv("replay", "--port", path, "--json", str(record))
    assert (code, err) == (0, "")
    summary = json.loads(out)
    assert (summary["frames"], summary["sent"], summary["timed"]) == (3, 3, False)
    # Exactly as recorded: one stop, no repeat added.
    assert read_all(master, 24) == bytes.fromhex(GOTO_3 + STOP_1 + WASH_ON_96)


@pytest.mark.slow
def test_replay_timed_keeps_the_intervals(bbv: Cli) -> None:
    stdin = (
        f"2026-03-01T22:00:00+00:00 {GOTO_3}\n"
        f"2026-03-01T22:00:00.3+00:00 {STOP_1}\n"
        f"2026-03-01T22:00:00.6+00:00 {GOTO_3}\n"
    )
    started = time.monotonic()
    code, out, _ = bbv("replay", "--port", "loop://", "--timed", "-", stdin=stdin)
    assert code == 0
    assert out.startswith("replayed 3 of 3 frame(s) from <stdin>")
    assert time.monotonic() - started >= 0.6  # the recording spans 0.6 s


class Talker:
    """Writes ``data`` into the far side of a pty every 50 ms until stopped.

    pyserial discards pending input when it opens a port, so a monitor sees only what
    arrives after it has opened: repeating the bytes makes the test independent of
    how long the monitor takes to get there.
    """

    def __init__(self, fd: int, data: bytes) -> None:
        self._fd, self._data = fd, data
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            os.write(self._fd, self._data)

    def __enter__(self) -> Talker:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


@pytest.mark.slow
def test_monitor_prints_frames_and_garbage(bbv: Cli, pty: tuple[int, str]) -> None:
    master, path = pty
    with Talker(master, bytes.fromhex("55 " + GOTO_3 + WASH_ON_96)):
        code, out, err = bbv("monitor", "--port", path, "--count", "2", "--duration", "5s")
    assert code == 0
    rows = [line.split("  ", 1)[1] for line in out.splitlines()]
    # (The monitor may have opened the port mid-way through a write: hence [-3:].)
    assert rows[-3].startswith("skipped") and rows[-3].endswith(" 55")
    assert rows[-2:] == [f"{GOTO_3}  address 1: goto 3", f"{WASH_ON_96}  address 96: aux wash on"]
    # The status goes to stderr: stdout stays a recording that bbv replay reads back.
    listening, summary = err.splitlines()
    assert listening == f"bbv: listening on {path}"
    assert re.fullmatch(
        rf"bbv: watched {path} for \d+\.\d s: 2 frame\(s\) \(address 1: 1 goto; "
        r"address 96: 1 aux-on\), [1-9]\d* garbage byte\(s\)",
        summary,
    ), summary


@pytest.mark.slow
def test_monitor_json_lines_and_duration(bbv: Cli, pty: tuple[int, str]) -> None:
    master, path = pty
    with Talker(master, bytes.fromhex(GOTO_3)):
        code, out, err = bbv("monitor", "--port", path, "--json", "--duration", "0.5s")
    assert code == 0
    rows = [json.loads(line) for line in out.splitlines()]
    frames = [row for row in rows if "hex" in row]
    assert frames, "the monitor saw no frame in 0.5 s"
    row = frames[-1]
    assert (row["address"], row["hex"], row["command"]) == (1, GOTO_3, "goto 3")
    assert row["kind"] == "goto"
    assert row["at"].endswith("+00:00")
    listening, summary = (json.loads(line) for line in err.splitlines())
    assert listening == {"event": "listening", "port": path}
    assert (summary["event"], summary["port"]) == ("summary", path)
    assert summary["frames"] == len(frames) and summary["addresses"] == {"1": {"goto": len(frames)}}
    assert 0.5 <= summary["seconds"] < 1.5
    assert summary["garbage_bytes"] == sum(row.get("bytes", 0) for row in rows)


@pytest.mark.slow
def test_monitor_on_a_port_in_use_names_the_tap(bbv: Cli, pty: tuple[int, str]) -> None:
    _, path = pty
    holder = open_transport(path)  # as an engine or bbv send holds its line
    try:
        code, out, err = bbv("monitor", "--port", path, "--duration", "1s")
    finally:
        holder.close()
    assert (code, out) == (1, "")
    assert err.startswith(f"bbv: error: cannot open port {path}: in use by another program")
    assert "a monitor cannot share a port with the program that drives it" in err
    assert "bbv simulate --tap tcp://127.0.0.1:0" in err
    assert err.count("\n") == 1, "one line"


@pytest.mark.slow
def test_monitor_output_replays(bbv: Cli, tmp_path: Path, pty: tuple[int, str]) -> None:
    master, path = pty
    with Talker(master, bytes.fromhex(GOTO_3 + WASH_ON_96)):
        _, out, _ = bbv("monitor", "--port", path, "--count", "2", "--duration", "5s")
    recording = tmp_path / "rec.txt"
    recording.write_text(out, encoding="utf-8")
    code, out, _ = bbv("replay", "--port", "loop://", "--timed", str(recording))
    assert code == 0
    assert out.startswith("replayed 2 of 2 frame(s)")


# -- REPORT POSITION: the answer on the receive pair -------------------------------------

REPORT_3 = "B0 02 00 03 00 63 BF 6D"  # address 3, save preset 99: 0x0F ^ 0x02 ^ 0x03 ^ 0x63
# Address 3 at pan 728 (0x2D8: high 0x05, low 0x58), tilt 767 (0x2FF: 0x05 0x7F), zoom 0,
# focus 512 (0x200: 0x04 0x00); checksum = XOR of the first 11 bytes.
ANSWER_3 = "B0 02 05 58 05 7F 00 00 04 00 BF 2E"
ANSWER_4 = "B0 03 00 00 00 00 00 00 00 00 BF 0C"  # address 4, all zero


class Receiver:
    """The far end of a pty: once the REPORT POSITION frame arrives, answers ``answer``."""

    def __init__(self, fd: int, answer: bytes) -> None:
        self._fd, self._answer = fd, answer
        self.heard = b""
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        self.heard = read_all(self._fd, 8)
        if self.heard == bytes.fromhex(REPORT_3):
            os.write(self._fd, self._answer)

    def __enter__(self) -> Receiver:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._thread.join()


@pytest.mark.slow
def test_send_report_position_reads_and_decodes_the_answer(bbv: Cli, pty: tuple[int, str]) -> None:
    master, path = pty
    # Garbage and another address's report come first: only address 3's answer counts.
    noise = bytes.fromhex("55 BF " + ANSWER_4)
    with Receiver(master, noise + bytes.fromhex(ANSWER_3)):
        code, out, err = bbv("send", "--port", path, "3", "report-position")
    assert (code, err) == (0, "")
    sent, answer = (line.split("  ", 1)[1] for line in out.splitlines())
    assert sent == f"{REPORT_3}  address 3: report-position"
    assert answer == f"{ANSWER_3}  address 3: position pan 728 tilt 767 zoom 0 focus 512"


@pytest.mark.slow
def test_send_report_position_json(bbv: Cli, pty: tuple[int, str]) -> None:
    master, path = pty
    with Receiver(master, bytes.fromhex(ANSWER_3)):
        code, out, _ = bbv("send", "--port", path, "--json", "3", "report-position")
    assert code == 0
    sent, answer = (json.loads(line) for line in out.splitlines())
    assert sent["hex"] == REPORT_3
    assert answer == {
        "at": answer["at"],
        "address": 3,
        "answer": ANSWER_3,
        "kind": "position",
        "pan": 728,
        "tilt": 767,
        "zoom": 0,
        "focus": 512,
    }


@pytest.mark.slow
def test_send_report_position_without_an_answer_says_so(bbv: Cli, pty: tuple[int, str]) -> None:
    master, path = pty
    with Receiver(master, bytes.fromhex(ANSWER_4)):  # somebody else's answer only
        code, out, err = bbv(
            "send", "--port", path, "--answer-timeout", "0.3s", "3", "report-position"
        )
    assert code == 1
    assert out.splitlines()[0].endswith(f"{REPORT_3}  address 3: report-position")
    assert err == (
        "bbv: error: no position report from address 3 within 0.3 s (received 1 report(s) "
        "from other addresses); the spec marks REPORT POSITION as proposed, so receivers "
        "may not answer\n"
    )


@pytest.mark.slow
def test_send_report_position_answered_by_the_simulator(bbv: Cli) -> None:
    code, out, err = bbv("send", "--port", "sim://cli-report?addresses=1-4", "4", "report-position")
    assert (code, err) == (0, "")
    _, answer_hex, words = out.splitlines()[1].split("  ")
    line = SimLine.named("cli-report")
    assert line.stats().reports == 1
    # What the receiver said is what its state was (it has not moved since).
    report = PositionReport.from_bytes(bytes.fromhex(answer_hex))
    assert report == line.receivers[4].report_at(line.clock.monotonic())
    assert words == (
        f"address 4: position pan {report.pan} tilt {report.tilt} zoom {report.zoom} "
        f"focus {report.focus}"
    )


@pytest.fixture
def rfc2217_line() -> Iterator[tuple[str, SimLine]]:
    """An RFC 2217 device server in front of a simulated line: (URL, line)."""
    install()
    port = SimSerial("sim://cli-rfc2217?addresses=1-4")
    server = Rfc2217Server(port)
    try:
        assert port.line is not None
        yield server.url, port.line
    finally:
        server.close()
        port.close()
        reset_lines()


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:set(Daemon|Name).. is deprecated:DeprecationWarning")
def test_send_through_an_rfc2217_server(bbv: Cli, rfc2217_line: tuple[str, SimLine]) -> None:
    url, line = rfc2217_line
    heard: list[TraceEvent] = []
    news = threading.Condition()

    def trace(event: TraceEvent) -> None:
        # Called under the line's lock: only the list is touched here.
        with news:
            heard.append(event)
            news.notify_all()

    line.trace = trace
    code, out, err = bbv("send", "--port", url, "1", "goto", "3")
    assert (code, err) == (0, "")
    assert out.splitlines()[0].endswith(f"{GOTO_3}  address 1: goto 3")
    # bbv is done once the frame is on the socket; the server hands it on after that.
    with news:
        assert news.wait_for(lambda: bool(heard), 5.0)
    assert [(e.address, e.command) for e in heard] == [(1, GotoPreset(3))]


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:set(Daemon|Name).. is deprecated:DeprecationWarning")
def test_send_report_position_through_an_rfc2217_server(
    bbv: Cli, rfc2217_line: tuple[str, SimLine]
) -> None:
    url, line = rfc2217_line
    code, out, err = bbv("send", "--port", url, "3", "report-position")
    assert (code, err) == (0, "")
    _, answer_hex, words = out.splitlines()[1].split("  ")
    assert PositionReport.from_bytes(bytes.fromhex(answer_hex)).address == 3
    assert words.startswith("address 3: position pan ")
    assert line.stats().reports == 1


@pytest.mark.slow
def test_replay_of_one_frame_prints_no_rate(bbv: Cli) -> None:
    code, out, _ = bbv("replay", "--port", "loop://", "-", stdin=f"{GOTO_3}\n")
    assert code == 0
    assert out.startswith("replayed 1 of 1 frame(s) from <stdin> in ")
    assert out.endswith(" s (line limit 120.0 frames/s)\n")
    assert "None" not in out
