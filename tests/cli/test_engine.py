"""``bbv control``, ``bbv status`` and ``bbv run``, in-process.

``control`` and ``status`` talk HTTP to a real control API in front of an engine that
runs on a fake clock (the test moves time), so what reached the simulated line is exact.
"""

from __future__ import annotations

import io
import json
import logging
import socket
import sys
import textwrap
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import pytest

from scheduler.cli import main
from scheduler.engine.control import ControlServer
from scheduler.engine.testing import SITE, Rig
from scheduler.protocol import AuxOff, AuxOn, GotoPreset, Move, Pan, Stop

T0 = datetime(2026, 3, 2, 9, 59, 50, tzinfo=UTC)
WALK = """\
tours:
  walk:
    cameras: [gate]
    schedule: {window: {from: "10:00", to: "11:00"}}
    steps: [{goto: 2}, {goto: 3}]
"""


@pytest.fixture
def served() -> Iterator[tuple[Rig, str]]:
    rig = Rig({"site.yaml": SITE, "walk.yaml": WALK}, T0, presets={1: [1, 2, 3]})
    server = ControlServer(rig.engine, "127.0.0.1", 0)
    server.start()
    host, port = server.address
    try:
        yield rig, f"{host}:{port}"
    finally:
        server.stop()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_control_sends_a_timed_move(
    served: tuple[Rig, str], capsys: pytest.CaptureFixture[str]
) -> None:
    rig, api = served
    rig.run(11)  # the tour is running
    code = main(["control", "gate", "move", "left", "--speed", "0x10", "--for", "2s", "--api", api])
    out = capsys.readouterr().out
    assert code == 0
    assert out.startswith("gate: move left pan-speed=0x10 tilt-speed=0x10 for 2 s sent;")
    assert "manual control lapses at 10:00:33" in out  # 10:00:01 + 2 s + resume_after 30 s
    t0 = rig.clock.monotonic() - rig.mono0
    rig.run(3)
    after = [(round(t - t0, 3), c) for t, c in rig.commands(1) if t >= t0]
    assert after[0] == (0.0, Move(pan=Pan.LEFT, pan_speed=0x10, tilt_speed=0x10))
    assert (2.0, Stop()) in after


def test_control_speed_0x40_pans_at_full_speed(
    served: tuple[Rig, str], capsys: pytest.CaptureFixture[str]
) -> None:
    rig, api = served
    code = main(["control", "gate", "move", "left", "--speed", "0x40", "--api", api])
    assert code == 0, capsys.readouterr().err
    rig.run(1)
    moves = [c for _, c in rig.commands(1) if isinstance(c, Move)]
    assert moves == [Move(pan=Pan.LEFT, pan_speed=0x40, tilt_speed=0x3F)]


def test_control_speed_0x40_is_refused_when_tilt_moves(
    served: tuple[Rig, str], capsys: pytest.CaptureFixture[str]
) -> None:
    rig, api = served
    code = main(["control", "gate", "move", "left", "up", "--speed", "0x40", "--api", api])
    err = capsys.readouterr().err
    assert code == 1
    assert err.startswith("bbv: error: ") and err.count("\n") == 1, err
    assert "tilt speed must be 0-63, got 64" in err
    rig.run(1)
    assert not [c for _, c in rig.commands(1) if isinstance(c, Move)]


def test_control_speed_help_gives_both_ranges(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["control", "--help"]) == 0
    help_text = " ".join(capsys.readouterr().out.split())
    assert "pan 0x00-0x40, tilt 0x00-0x3F" in help_text


def test_control_takes_numbers_with_leading_zeros(
    served: tuple[Rig, str], capsys: pytest.CaptureFixture[str]
) -> None:
    rig, api = served
    code = main(["control", "01", "goto", "03", "--api", api])
    assert code == 0, capsys.readouterr().err
    rig.run(1)
    assert GotoPreset(3) in [c for _, c in rig.commands(1)]


def test_control_aux_for_a_duration(
    served: tuple[Rig, str], capsys: pytest.CaptureFixture[str]
) -> None:
    rig, api = served
    assert main(["control", "1", "aux", "wiper", "on", "--for", "10s", "--api", api]) == 0
    rig.run(11)
    cmds = [c for _, c in rig.commands(1)]
    assert AuxOn(2) in cmds and AuxOff(2) in cmds


def test_hold_and_release(served: tuple[Rig, str], capsys: pytest.CaptureFixture[str]) -> None:
    rig, api = served
    rig.run(11)
    assert main(["control", "gate", "hold", "--for", "10m", "--api", api]) == 0
    assert capsys.readouterr().out.strip() == "gate: held until 10:10:01"
    rig.run(60)
    assert main(["control", "gate", "release", "--api", api]) == 0
    assert capsys.readouterr().out.strip() == "gate: released; walk drives it"


def test_audit_names_who_asked(served: tuple[Rig, str]) -> None:
    rig, api = served
    main(["control", "gate", "goto", "3", "--api", api])
    (entry,) = rig.records.audited
    assert entry["action"] == "goto 3" and entry["camera"] == "gate"
    assert entry["actor"].endswith("via 127.0.0.1") and "@" in entry["actor"]


def test_status_json_and_table(served: tuple[Rig, str], capsys: pytest.CaptureFixture[str]) -> None:
    rig, api = served
    rig.run(11)
    assert main(["status", "--json", "--api", api]) == 0
    status = json.loads(capsys.readouterr().out)
    gate = status["cameras"][0]
    assert (gate["camera"], gate["owner"], gate["run"], gate["step"]) == ("gate", "tour", "walk", 1)
    assert status["buses"][0]["port_state"] == "open"
    assert status["buses"][0]["pacing"] == "software", "a sim:// line is paced by the arbiter"
    assert main(["status", "--api", api]) == 0
    table = capsys.readouterr().out
    assert "gate" in table and "walk" in table and "goto 2" in table
    assert "sched late" in table and "p50/p99 ms" in table, "the scheduled lane's lateness"


def test_status_at_80_columns_from_the_environment(
    served: tuple[Rig, str], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    rig, api = served
    rig.run(11)
    monkeypatch.setenv("COLUMNS", "80")
    assert main(["status", "--api", api]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert max(map(len, lines)) <= 80
    assert [line.split()[0] for line in lines if line.startswith(("gate ", "quay "))] == [
        "gate",
        "quay",
    ]
    assert lines[0].startswith("test-site · engine running · 10:00:01 UTC")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["control", "ghost", "stop"], "no camera 'ghost' on site test-site"),
        (["control", "gate", "fly"], "unknown command 'fly'"),
        (["control", "gate", "goto", "2", "--for", "5s"], "--for applies to move"),
        (["control", "gate", "hold", "now"], "hold takes no words"),
        (["control", "gate", "stop", "--for", "soon"], "--for 'soon' is not a duration"),
    ],
)
def test_control_errors_are_one_line(
    served: tuple[Rig, str], capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    _, api = served
    assert main([*argv, "--api", api]) == 1
    err = capsys.readouterr().err
    assert err.startswith("bbv: error: ") and message in err
    assert err.count("\n") == 1


@pytest.mark.parametrize("argv", [["status"], ["control", "gate", "stop"]])
def test_no_engine_running_is_one_clear_line(
    capsys: pytest.CaptureFixture[str], argv: list[str]
) -> None:
    port = free_port()
    assert main([*argv, "--api", f"127.0.0.1:{port}"]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"bbv: error: no engine answers at http://127.0.0.1:{port}")
    assert "start one with `bbv run`" in err


def test_run_help_teaches(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--help"]) == 0
    out = capsys.readouterr().out
    assert "bbv run --tours tours/ --duration 1m" in out
    assert "exit codes:" in out


def _tour_files(tmp_path: Path) -> Path:
    now = datetime.now(UTC)
    start = now.replace(second=0, microsecond=0)
    site = SITE.replace("PORT", f"sim://cli-run-{tmp_path.name}")
    tours = textwrap.dedent(
        f"""\
        tours:
          quick:
            cameras: [gate]
            schedule: {{window: {{from: "{start:%H:%M}", to: "23:59"}}}}
            dwell: 1s
            steps: [{{goto: 2, transit: 0s}}, {{goto: 3, transit: 0s}}]
        """
    )
    folder = tmp_path / "site"
    folder.mkdir()
    (folder / "site.yaml").write_text(site)
    (folder / "tours.yaml").write_text(tours)
    return folder


@pytest.mark.slow
def test_run_for_a_duration_stops_cleanly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = _tour_files(tmp_path)
    db = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    argv = ["run", "--tours", str(folder), "--db", db, "--no-api", "--no-live", "--duration", "2s"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "running site test-site" in out
    assert "stopping (duration over)" in out and "engine stopped" in out


@pytest.mark.slow
def test_run_verbose_logs_every_frame_sent(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = _tour_files(tmp_path)
    db = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    argv = ["run", "--tours", str(folder), "--db", db, "--no-api", "--no-live", "--duration", "2s"]
    level = logging.getLogger("scheduler").level
    try:
        assert main([*argv, "-v"]) == 0
    finally:
        logging.getLogger("scheduler").setLevel(level)
    lines = capsys.readouterr().out.splitlines()
    sent = [line for line in lines if " DEBUG scheduler.engine.buses: bus main: " in line]
    assert any("address 1: stop (safety, tag startup" in line for line in sent)
    assert any("B0 00 00 07 00 02 BF 0A  address 1: goto 2 (scheduled" in line for line in sent)


def test_run_on_a_url_with_no_database_refuses_and_makes_none(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    typo = tmp_path / "typo.sqlite"
    assert main(["run", "--db", f"sqlite:///{typo}", "--no-api", "--no-live"]) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"bbv: error: no bbv database at sqlite:///{typo}")
    assert line.endswith("or try the example site with `bbv run --demo`")
    assert not typo.exists(), "no database made, and no example run on it"


def test_run_on_a_database_with_no_site_says_how_to_store_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from scheduler.store import open_database

    db = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    open_database(db).close()
    assert main(["run", "--db", db, "--no-api", "--no-live"]) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line == (
        f"bbv: error: no site stored in {db}: store one with `bbv tour apply DIR --db URL` "
        "(`bbv init DIR` writes a first one), or try the example site with `bbv run --demo`"
    )


@pytest.mark.slow
def test_run_demo_drives_the_example_site(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    argv = ["run", "--demo", "--db", db, "--no-api", "--no-live", "--duration", "1s"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "running site harbour-yard" in out


def test_run_takes_the_api_address_from_the_environment(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # The same source as status and control: a beyond-loopback address from $BBV_API
    # is refused without a token, as the flag's would be.
    monkeypatch.delenv("BBV_API_TOKEN", raising=False)
    monkeypatch.setenv("BBV_API", "0.0.0.0:0")
    folder = _tour_files(tmp_path)
    db = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    assert main(["run", "--tours", str(folder), "--db", db, "--no-live"]) == 1
    assert "0.0.0.0" in capsys.readouterr().err


def test_run_refuses_a_bad_tours_dir(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    db = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    assert main(["run", "--tours", str(tmp_path / "nowhere"), "--db", db, "--no-api"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("bbv: error: ") and "nowhere" in err


def test_run_refuses_an_api_beyond_loopback_without_a_token(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("BBV_API_TOKEN", raising=False)
    folder = _tour_files(tmp_path)
    db = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    argv = ["run", "--tours", str(folder), "--db", db, "--api", "0.0.0.0:0", "--no-live"]
    assert main(argv) == 1
    assert "give a token" in capsys.readouterr().err


def test_control_sends_a_goto(served: tuple[Rig, str]) -> None:
    rig, api = served
    assert main(["control", "gate", "goto", "3", "--api", api]) == 0
    rig.run(1)
    assert GotoPreset(3) in [c for _, c in rig.commands(1)]


@pytest.mark.parametrize(
    ("api", "message"),
    [
        ("nohost", "API address must be HOST:PORT, got 'nohost'"),
        ("127.0.0.1:99999", "API port must be 0-65535"),
        ("0.0.0.0:0", "give a token"),
    ],
)
def test_run_refuses_a_bad_api_before_it_opens_the_database(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    api: str,
    message: str,
) -> None:
    monkeypatch.delenv("BBV_API_TOKEN", raising=False)
    folder = _tour_files(tmp_path)
    path = tmp_path / "bbv.sqlite"
    argv = ["run", "--tours", str(folder), "--db", f"sqlite:///{path}", "--api", api, "--no-live"]
    assert main(argv) == 1
    captured = capsys.readouterr()
    assert captured.err.startswith("bbv: error: ") and message in captured.err
    assert captured.err.count("\n") == 1
    assert not path.exists(), "nothing was opened or created for a run that cannot start"
    assert "running site" not in captured.out


class _ClosedPipe(io.StringIO):
    def write(self, text: str) -> int:
        raise BrokenPipeError(32, "Broken pipe")


def test_run_logs_to_a_closed_stdout_without_tracebacks(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # `bbv run | head`, or journald restarted under a service: the engine goes on.
    from scheduler.engine import daemon

    monkeypatch.setattr(sys, "stdout", _ClosedPipe())
    handler = daemon._setup_logging(None, verbose=False)
    try:
        logging.getLogger("scheduler.engine").info("engine running")
    finally:
        logging.getLogger("scheduler").removeHandler(handler)
    assert capsys.readouterr().err == ""
