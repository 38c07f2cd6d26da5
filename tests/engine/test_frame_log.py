"""``bbv run -v``: one log line per frame sent, and none without it."""

from __future__ import annotations

import logging
from datetime import UTC, datetime

import pytest

from scheduler.bus.events import SentFrame
from scheduler.bus.lanes import Lane
from scheduler.engine.buses import frame_line
from scheduler.engine.testing import SITE, Rig
from scheduler.protocol import GotoPreset, Stop, encode

T0 = datetime(2026, 3, 2, 9, 59, 50, tzinfo=UTC)
WALK = """\
tours:
  walk:
    cameras: [gate]
    schedule: {window: {from: "10:00", to: "11:00"}}
    steps: [{goto: 2}, {goto: 3}]
"""
LOGGER = "scheduler.engine.buses"


def frame_lines(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [
        r.getMessage()
        for r in caplog.records
        if r.name == LOGGER and r.levelno == logging.DEBUG and "  address " in r.getMessage()
    ]


def test_every_frame_sent_is_logged_when_debug_is_on(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG, logger=LOGGER)
    rig = Rig({"site.yaml": SITE, "walk.yaml": WALK}, T0, presets={1: [1, 2, 3]})
    rig.run(20)
    sent = [r.frame for r in rig.received()]
    lines = frame_lines(caplog)
    # One line per frame on the wire, in order, each naming its bus.
    assert len(lines) == len(sent) > 0
    assert [line.split(": ", 1)[1].split("  ")[0] for line in lines] == [f.hex() for f in sent]
    assert all(line.startswith("bus main: ") for line in lines)
    goto_2 = encode(1, GotoPreset(2)).hex()
    assert any(f"{goto_2}  address 1: goto 2 (scheduled, " in line for line in lines)


def test_no_frame_is_logged_without_debug(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger=LOGGER)
    rig = Rig({"site.yaml": SITE, "walk.yaml": WALK}, T0, presets={1: [1, 2, 3]})
    rig.run(20)
    assert rig.received(), "frames went out"
    assert frame_lines(caplog) == []


def _sent(**kw: object) -> SentFrame:
    fields: dict[str, object] = {
        "at_monotonic": 0.0,
        "wall": T0,
        "address": 1,
        "command": Stop(),
        "frame": encode(1, Stop()),
        "lane": Lane.SAFETY,
        "tag": None,
        "lateness": 0.0004,
    }
    return SentFrame(**(fields | kw))  # type: ignore[arg-type]


# (event, line, why)
LINES = [
    (_sent(), "B0 00 00 00 00 00 BF 0F  address 1: stop (safety, +0.4 ms)", "the plain case"),
    (
        _sent(copy=2, tag="startup"),
        "B0 00 00 00 00 00 BF 0F  address 1: stop (safety, tag startup, copy 2, +0.4 ms)",
        "a stop's repeat, with its tag",
    ),
    (
        _sent(
            command=GotoPreset(3),
            frame=encode(1, GotoPreset(3)),
            lane=Lane.SCHEDULED,
            lateness=1.25,
            late=True,
        ),
        "B0 00 00 07 00 03 BF 0B  address 1: goto 3 (scheduled, +1250.0 ms, past its deadline)",
        "sent late",
    ),
]


@pytest.mark.parametrize(("event", "line", "why"), LINES, ids=[r[-1] for r in LINES])
def test_frame_line(event: SentFrame, line: str, why: str) -> None:
    assert frame_line(event) == line, why
