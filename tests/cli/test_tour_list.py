"""``bbv tour list``'s NEXT RUN: what the schedule says, never a claim about an engine."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path
from zoneinfo import ZoneInfo

import pytest

from scheduler.cli import main
from scheduler.cli.store import _when
from scheduler.engine.testing import SITE

NOW = datetime(2026, 3, 2, 16, 45, tzinfo=UTC)
UTC_ZONE = ZoneInfo("UTC")

# (instant, text, why)
WHEN = [
    (None, "-", "no next run"),
    (NOW - timedelta(minutes=6), "window open since 16:39 UTC", "an open window is no run"),
    (NOW, "window open since 16:45 UTC", "a window opening this instant"),
    (NOW + timedelta(hours=1), "17:45 UTC", "a window still to come today"),
    (NOW + timedelta(days=1), "2026-03-03 16:45 UTC", "another day is dated"),
    (NOW - timedelta(hours=18), "window open since 2026-03-01 22:45 UTC", "since yesterday"),
]


@pytest.mark.parametrize(("instant", "text", "why"), WHEN, ids=[r[-1] for r in WHEN])
def test_next_run_words(instant: datetime | None, text: str, why: str) -> None:
    assert _when(instant, UTC_ZONE, NOW) == text, why


def test_an_open_window_with_no_engine_is_not_called_running(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    now = datetime.now(UTC)
    # Open now, also when the window crosses midnight (an overnight window).
    start, end = now - timedelta(minutes=5), now + timedelta(hours=1)
    folder = tmp_path / "site"
    folder.mkdir()
    (folder / "site.yaml").write_text(SITE.replace("PORT", "sim://tour-list"))
    (folder / "tours.yaml").write_text(
        "tours:\n"
        "  walk:\n"
        "    cameras: [gate]\n"
        f'    schedule: {{window: {{from: "{start:%H:%M}", to: "{end:%H:%M}"}}}}\n'
        "    steps: [{goto: 2}, {goto: 3}]\n"
    )
    db = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    assert main(["tour", "apply", str(folder), "--db", db]) == 0
    capsys.readouterr()
    assert main(["tour", "list", "--db", db]) == 0
    out = capsys.readouterr().out
    (row,) = [line for line in out.splitlines() if line.startswith("walk ")]
    assert f"window open since {start:%H:%M} UTC" in row
    assert "running" not in out
