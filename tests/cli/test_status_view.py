"""``bbv status`` and the live view of ``bbv run`` at fixed terminal widths: every
camera's name whole, no column narrower than its header, what is left out named."""

from __future__ import annotations

import io
from typing import Any

import pytest
from rich.console import Console

from scheduler.cli.engine import (
    _BUS_COLUMNS,
    _CAMERA_COLUMNS,
    FitColumn,
    FittedTable,
    status_tables,
)

NAMES = ["gate", "harbour-east-approach", "quay-north-loading-bay-7", "car-park", "q"]


def _status(names: list[str]) -> dict[str, Any]:
    return {
        "engine": {
            "site": "harbour",
            "timezone": "Europe/London",
            "state": "running",
            "now": "2026-07-02T21:10:05+00:00",
        },
        "cameras": [
            {
                "camera": name,
                "bus": "main" if i % 2 else "north",
                "address": i + 1,
                "owner": "maintenance" if i == 1 else "tour",
                "run": "night-perimeter-with-a-long-name",
                "step": 3,
                "step_text": "goto 12 then patrol 1 for 5m",
                "next_step_at": "2026-07-02T21:10:35+00:00",
                "relays": ["lights", "wash"] if i == 2 else [],
                "last_frame": {"at": "2026-07-01T21:10:00.123+00:00", "command": "goto 12"},
            }
            for i, name in enumerate(names)
        ],
        "buses": [
            {
                "bus": bus,
                "port": port,
                "port_state": "open",
                "pacing": "uart",
                "frames_per_s": 2.5,
                "utilisation": 0.02,
                "queue": 0,
                "scheduled_lateness_p50_ms": 0.1,
                "scheduled_lateness_p99_ms": 1.2,
                "drops": 0,
            }
            for bus, port in (
                ("main", "socket://10.0.0.20:4001"),
                ("north", "/dev/serial/by-id/usb-FTDI_FT232R_USB_UART_A10K1234-if00-port0"),
            )
        ],
    }


def _render(status: dict[str, Any], width: int, *, utc: bool = False) -> str:
    out = io.StringIO()
    console = Console(file=out, width=width, color_system=None)
    for renderable in status_tables(status, utc=utc):
        console.print(renderable)
    return out.getvalue()


def _header(text: str, first: str) -> str:
    """The header lines of the table whose header starts with ``first``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(first))
    start -= bool(start and lines[start - 1].strip() and "·" not in lines[start - 1])
    end = next(i for i in range(start, len(lines)) if lines[i].startswith("──"))
    return "\n".join(lines[start:end])


def _shown(header: str, columns: tuple[FitColumn, ...]) -> list[str]:
    return [c.header for c in columns if all(p in header for p in c.header.splitlines())]


@pytest.mark.parametrize("width", [80, 200])
def test_every_camera_whole_and_no_header_cut(width: int) -> None:
    text = _render(_status(NAMES), width)
    lines = text.splitlines()
    assert max(map(len, lines)) <= width, "nothing runs past the terminal's edge"
    for name in NAMES:
        assert any(line.startswith(f"{name} ") for line in lines), f"{name} is cut"
    for first, columns in (("camera", _CAMERA_COLUMNS), ("bus ", _BUS_COLUMNS)):
        header = _header(text, first)
        shown = _shown(header, columns)
        hidden = [c.header.replace("\n", " ") for c in columns if c.header not in shown]
        # A column is there with its whole header, or named as left out: never a stub.
        if hidden:
            assert f"not shown at this width: {', '.join(hidden)}" in text.replace("\n", " ")
        assert "…" not in header


def test_80_columns_keeps_the_first_columns_and_drops_the_last() -> None:
    text = _render(_status(NAMES), 80)
    camera_header = _header(text, "camera")
    assert _shown(camera_header, _CAMERA_COLUMNS)[:4] == ["camera", "addr", "owner", "tour/job"]
    assert "last frame" not in camera_header
    assert "not shown at this width:" in text
    assert "night-perimeter…" in text, "a long tour name is cut with an ellipsis"


def test_200_columns_shows_everything_uncut() -> None:
    text = _render(_status(NAMES), 200)
    assert "not shown" not in text and "…" not in text
    assert "night-perimeter-with-a-long-name" in text
    assert "/dev/serial/by-id/usb-FTDI_FT232R_USB_UART_A10K1234-if00-port0" in text


def test_times_carry_the_zone_and_a_date_when_not_today() -> None:
    text = _render(_status(["gate"]), 200)
    assert "harbour · engine running · 22:10:05 BST" in text
    assert "22:10:35 BST" in text, "next step: today in London, summer time"
    assert "2026-07-01 22:10:00 BST goto 12" in text, "the last frame was yesterday"
    utc = _render(_status(["gate"]), 200, utc=True)
    assert "21:10:05 UTC" in utc and "2026-07-01 21:10:00 UTC goto 12" in utc
    assert "BST" not in utc


def test_widths_never_go_below_a_header_at_any_width() -> None:
    status = _status(NAMES * 3)
    for width in range(40, 221, 7):
        for table in status_tables(status)[::2]:
            assert isinstance(table, FittedTable)
            widths = table.widths(width)
            for i, cells in widths.items():
                header = max(map(len, table.columns[i].header.splitlines()))
                assert cells >= header, (width, table.columns[i].header)
            assert 0 in widths, "the first column (the name) is never left out"


def test_a_resized_terminal_redraws_to_its_new_width() -> None:
    # The live view draws the same renderables again and again: width is decided then.
    (cameras, *_) = status_tables(_status(NAMES))
    narrow, wide = io.StringIO(), io.StringIO()
    Console(file=narrow, width=80).print(cameras)
    Console(file=wide, width=200).print(cameras)
    assert max(map(len, narrow.getvalue().splitlines())) <= 80
    assert "last frame" in wide.getvalue() and "last frame" not in _header(
        narrow.getvalue(), "camera"
    )
