"""``sim://`` through ``serial.serial_for_url``, as every transport opens ports."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest
import serial
from serial.serialutil import PortNotOpenError, SerialException

from scheduler.protocol import (
    Move,
    Pan,
    PositionReport,
    ReportPosition,
    SavePreset,
    Stop,
    encode,
)
from scheduler.sim.line import SimLine, get_line, reset_lines
from scheduler.sim.protocol_sim import install
from scheduler.testing import FakeClock


@pytest.fixture(autouse=True)
def _handler() -> Iterator[None]:
    install()
    reset_lines()
    yield
    reset_lines()


def test_install_is_idempotent() -> None:
    install()
    assert serial.protocol_handler_packages.count("scheduler.sim") == 1


def test_open_write_and_read_an_answer() -> None:
    port = serial.serial_for_url("sim://yard?addresses=1-4", timeout=0)
    try:
        assert port.line is get_line("yard")
        assert port.line.addresses == (1, 2, 3, 4)
        port.write(encode(2, ReportPosition()).to_bytes())
        assert port.in_waiting == 12
        report = PositionReport.from_bytes(port.read(12))
        assert report == PositionReport(2, pan=0, tilt=767, zoom=0, focus=512)
        assert port.read(1) == b"", "timeout 0 never waits"
    finally:
        port.close()


def test_opened_twice_in_a_process_is_one_line() -> None:
    first = serial.serial_for_url("sim://yard?addresses=1-8")
    second = serial.serial_for_url("sim://yard")
    try:
        first.write(encode(1, SavePreset(3)).to_bytes())
        assert second.line is first.line
        assert 3 in second.line.state(1).presets  # type: ignore[union-attr]
    finally:
        first.close()
        second.close()


def test_a_fake_clock_attached_before_opening_drives_the_receivers() -> None:
    clock = FakeClock()
    SimLine.named("bench", clock=clock)
    port = serial.serial_for_url("sim://bench")
    try:
        port.write(encode(5, Move(pan=Pan.RIGHT, pan_speed=0x40)).to_bytes())
        clock.advance(0.5)
        port.write(encode(5, Stop()).to_bytes())
        assert get_line("bench").state(5).pan == pytest.approx(50.0)
    finally:
        port.close()


def test_no_name_means_the_default_line() -> None:
    port = serial.serial_for_url("sim://")
    try:
        assert port.line is get_line("default")
        assert len(port.line.addresses) == 96
    finally:
        port.close()


def test_a_port_at_the_wrong_baud_rate_reaches_nobody() -> None:
    port = serial.serial_for_url("sim://yard", baudrate=19200)
    try:
        port.write(encode(1, ReportPosition()).to_bytes())
        assert port.line is not None
        assert port.line.received == []
        assert port.line.stats().garbage_bytes == 8
    finally:
        port.close()


def test_open_resets_unread_answers() -> None:
    SimLine.named("yard").write(encode(1, ReportPosition()).to_bytes())
    port = serial.serial_for_url("sim://yard", timeout=0)
    try:
        assert port.in_waiting == 0
    finally:
        port.close()


@pytest.mark.parametrize(
    ("url", "fragment", "why"),
    [
        ("sim://yard?speed=9", "unknown option 'speed'", "only addresses= is known"),
        ("sim://yard?addresses=0-3", "address must be 1-96, got 0", "addresses are 1-96"),
        ("sim://yard?addresses=x", "'x' is not a number", "address syntax"),
        ("sim://two words", "must be letters", "names go into URLs"),
        ("sim://yard/extra", "has no path", "no path part"),
        ("sim://taken?addresses=1-2", "already has receivers 1-4", "addresses must match"),
    ],
)
def test_bad_urls_are_serial_exceptions_that_say_why(url: str, fragment: str, why: str) -> None:
    SimLine.named("taken", range(1, 5))
    with pytest.raises(SerialException, match=fragment):
        serial.serial_for_url(url)


def test_unopened_port_refuses_io() -> None:
    port = serial.serial_for_url("sim://yard", do_not_open=True)
    with pytest.raises(PortNotOpenError):
        port.write(b"\xb0")
    with pytest.raises(PortNotOpenError):
        port.read(1)
    port.open()
    with pytest.raises(SerialException, match="already open"):
        port.open()
    port.close()
    with pytest.raises(PortNotOpenError):
        _ = port.in_waiting


@pytest.mark.slow
def test_blocking_read_wakes_when_an_answer_comes_and_on_close() -> None:
    port = serial.serial_for_url("sim://yard", timeout=5)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(port.read(12)))
    reader.start()
    writer = serial.serial_for_url("sim://yard")
    writer.write(encode(1, ReportPosition()).to_bytes())
    reader.join(timeout=5)
    assert len(got[0]) == 12
    waiting = threading.Thread(target=lambda: got.append(port.read(1)))
    waiting.start()
    port.cancel_read()
    waiting.join(timeout=5)
    assert not waiting.is_alive() and got[1] == b""
    port.close()
    writer.close()
