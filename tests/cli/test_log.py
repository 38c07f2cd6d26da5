"""``bbv log``: runs, audit and relay journal read back from a SQLite file."""

from __future__ import annotations

import json
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from scheduler.bus.place import BusPlace
from scheduler.cli import main
from scheduler.store import Journal, open_database

TOURS = Path(__file__).resolve().parents[2] / "tours"
NOW = datetime.now(UTC).replace(microsecond=0)


@pytest.fixture
def url(tmp_path: Path) -> str:
    """A database holding the example site and a little history of each kind."""
    url = f"sqlite:///{tmp_path / 'log.sqlite'}"
    assert main(["tour", "apply", str(TOURS), "--db", url]) == 0
    db = open_database(url)
    try:
        journal = Journal(db)
        main_bus = BusPlace.of("harbour-yard", "main", "sim://main")
        old = NOW - timedelta(days=2)
        run = journal.start_run(
            site="harbour-yard", kind="tour", name="night-perimeter", camera="gate", at=old
        )
        journal.end_run(run, outcome="completed", at=old + timedelta(hours=1))
        journal.start_run(
            site="harbour-yard", kind="job", name="nightly-wash", camera="quay", at=NOW
        )
        journal.audit(actor="ops@desk", action="goto 3", source="api", camera="quay", at=NOW)
        journal.audit(actor="ops@desk", action="hold", source="api", camera="gate", at=old)
        journal.record_on(main_bus, 2, 3, since=old, tag="wash", camera="quay")
        journal.record_off(main_bus, 2, 3, at=old + timedelta(seconds=8), reason="watchdog")
        journal.record_on(main_bus, 1, 1, since=NOW, tag="lights", camera="gate")
    finally:
        db.close()
    return url


def _log(capsys: pytest.CaptureFixture[str], url: str, *args: str) -> tuple[int, list[str], str]:
    capsys.readouterr()  # what the fixture printed
    code = main(["log", *args, "--db", url])
    out, err = capsys.readouterr()
    return code, out.splitlines(), err


def _local(instant: datetime, zone: str = "Europe/London") -> str:
    # The example site keeps London time; a date only for another day than today.
    from zoneinfo import ZoneInfo

    local = instant.astimezone(ZoneInfo(zone))
    today = datetime.now(UTC).astimezone(ZoneInfo(zone)).date()
    day = "" if local.date() == today else f"{local:%Y-%m-%d} "
    return f"{day}{local:%H:%M:%S %Z}"


def test_runs_newest_first_in_the_sites_zone(capsys: pytest.CaptureFixture[str], url: str) -> None:
    code, lines, _ = _log(capsys, url)
    old = NOW - timedelta(days=2)
    assert code == 0
    assert lines == [
        f"{_local(NOW)}  job nightly-wash on quay  running",
        f"{_local(old)}  tour night-perimeter on gate  until "
        f"{_local(old + timedelta(hours=1))} completed",
    ]


def test_filters_narrow_each_journal(capsys: pytest.CaptureFixture[str], url: str) -> None:
    assert _log(capsys, url, "runs", "--open")[1] == [
        f"{_local(NOW)}  job nightly-wash on quay  running"
    ]
    assert _log(capsys, url, "audit", "--since", "1d")[1] == [
        f"{_local(NOW)}  quay  goto 3  by ops@desk (api)"
    ]
    assert _log(capsys, url, "audit", "--camera", "gate")[1] == [
        f"{_local(NOW - timedelta(days=2))}  gate  hold  by ops@desk (api)"
    ]
    old = NOW - timedelta(days=2)
    assert _log(capsys, url, "relays")[1] == [
        f"{_local(NOW)}  gate aux 1 ON (lights)  still ON",
        f"{_local(old)}  quay aux 3 ON (wash)  OFF {_local(old + timedelta(seconds=8))} (watchdog)",
    ]
    assert _log(capsys, url, "relays", "--open", "--camera", "quay")[1] == [
        "no relays recorded that match"
    ]
    assert len(_log(capsys, url, "relays", "--limit", "1")[1]) == 1


def test_site_narrows_runs_and_relays_to_one_site_of_the_database(
    capsys: pytest.CaptureFixture[str], url: str
) -> None:
    # Another site keeping its records in the same database, with a bus "main" too.
    old = NOW - timedelta(days=2)
    with open_database(url) as db:
        journal = Journal(db)
        north = BusPlace.of("north", "main", "socket://10.0.0.5:4001")
        journal.record_on(north, 1, 2, since=old, tag="wiper", camera="gate")
        journal.start_run(site="north", kind="tour", name="walk", camera="gate", at=old)
    assert _log(capsys, url, "relays", "--open")[1] == [
        f"{_local(NOW)}  gate aux 1 ON (lights)  still ON",
        f"{_local(old)}  gate aux 2 ON (wiper)  still ON",
    ]
    assert _log(capsys, url, "relays", "--open", "--site", "north")[1] == [
        f"{_local(old)}  gate aux 2 ON (wiper)  still ON"
    ]
    assert _log(capsys, url, "relays", "--open", "--site", "harbour-yard")[1] == [
        f"{_local(NOW)}  gate aux 1 ON (lights)  still ON"
    ]
    assert _log(capsys, url, "runs", "--open", "--site", "north")[1] == [
        f"{_local(old)}  tour walk on gate  running"
    ]
    assert _log(capsys, url, "relays", "--site", "nowhere")[1] == ["no relays recorded that match"]


def test_utc_swaps_the_sites_zone_for_utc(capsys: pytest.CaptureFixture[str], url: str) -> None:
    code, lines, _ = _log(capsys, url, "audit", "--utc")
    assert code == 0
    assert lines == [
        f"{_local(NOW, 'UTC')}  quay  goto 3  by ops@desk (api)",
        f"{_local(NOW - timedelta(days=2), 'UTC')}  gate  hold  by ops@desk (api)",
    ]
    assert lines[1].startswith(f"{NOW - timedelta(days=2):%Y-%m-%d} "), "another day: dated"
    assert lines[0].split("  ")[0].endswith(" UTC")


def test_json_lines_carry_every_field(capsys: pytest.CaptureFixture[str], url: str) -> None:
    code, lines, _ = _log(capsys, url, "relays", "--open", "--json")
    assert code == 0
    (entry,) = [json.loads(line) for line in lines]
    assert (entry["camera"], entry["aux"], entry["off_at"], entry["tag"]) == (
        "gate",
        1,
        None,
        "lights",
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--limit", "0"], "bbv: error: --limit must be 1-100000, got '0'\n"),
        (
            ["--since", "soon"],
            "bbv: error: --since 'soon' is not a duration; write a duration with units, "
            "such as 500ms, 10s, 2m, 1h30m or 1d\n",
        ),
        (
            ["audit", "--open"],
            "bbv: error: --open goes with runs or relays: the audit log has nothing open\n",
        ),
        (
            ["audit", "--site", "north"],
            "bbv: error: --site goes with runs or relays: the audit log names no site\n",
        ),
    ],
)
def test_bad_arguments_are_one_line(
    capsys: pytest.CaptureFixture[str], url: str, args: list[str], message: str
) -> None:
    code, lines, err = _log(capsys, url, *args)
    assert (code, lines, err) == (1, [], message)


def test_an_empty_database_says_so(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'empty.sqlite'}"
    open_database(url).close()  # made, with its tables, and nothing recorded
    code, lines, _ = _log(capsys, url, "audit")
    assert (code, lines) == (0, ["no audit recorded yet"])


def test_no_database_at_the_url_is_said_and_none_is_made(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    typo = tmp_path / "typo.sqlite"
    code, lines, err = _log(capsys, f"sqlite:///{typo}", "audit")
    assert (code, lines) == (1, [])
    assert err.startswith(
        f"bbv: error: no bbv database at sqlite:///{typo} (there is no such file)"
    )
    assert not typo.exists()


def test_control_characters_in_stored_entries_print_escaped(
    capsys: pytest.CaptureFixture[str], url: str
) -> None:
    # Entries stored before the API checked actors: a newline forging a line of its
    # own, escape sequences that would clear and recolour the reader's terminal.
    forged = f"ops@desk\n{_local(NOW)}  gate  release  by root (api)"
    db = open_database(url)
    try:
        journal = Journal(db)
        journal.audit(actor=forged, action="stop", source="api", camera="gate", at=NOW)
        journal.audit(actor="\x1b[2J\x1b[31mops", action="hold", source="api", at=NOW)
        journal.audit(actor="ops\u202e@desk", action="release", source="api", at=NOW)
    finally:
        db.close()
    code, lines, _ = _log(capsys, url, "audit", "--since", "1h")
    assert code == 0
    assert sorted(lines) == sorted(
        [
            f"{_local(NOW)}  quay  goto 3  by ops@desk (api)",
            f"{_local(NOW)}  gate  stop  by ops@desk\\n{_local(NOW)}  gate  release  by root "
            "(api) (api)",
            f"{_local(NOW)}  hold  by \\x1b[2J\\x1b[31mops (api)",
            f"{_local(NOW)}  release  by ops\\u202e@desk (api)",
        ]
    )
    _, json_lines, _ = _log(capsys, url, "audit", "--since", "1h", "--json")
    assert forged in [json.loads(line)["actor"] for line in json_lines]
    assert all(line.isprintable() for line in json_lines)


# --- --follow -------------------------------------------------------------------------


class _LandingClock:
    """A clock whose every sleep is one poll interval in which ``landings`` happen:
    the n-th sleep runs the n-th landing (then jumps the time on); none sleeps."""

    def __init__(self, landings: list[Callable[[], None]]) -> None:
        self.landings = landings
        self.slept: list[float] = []
        self.at = NOW

    def now(self) -> datetime:
        return self.at

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.at += timedelta(seconds=seconds)
        if self.landings:
            self.landings.pop(0)()
        else:
            raise KeyboardInterrupt


def test_follow_prints_new_entries_as_they_land(
    capsys: pytest.CaptureFixture[str], url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    db = open_database(url)
    journal = Journal(db)
    later = NOW + timedelta(seconds=1)

    def lands() -> None:
        journal.audit(actor="ops@desk", action="stop", source="api", camera="gate", at=later)

    clock = _LandingClock([lands, lambda: None])
    monkeypatch.setattr("scheduler.clock.SystemClock", lambda: clock)
    try:
        code, lines, err = _log(capsys, url, "audit", "--follow")
    finally:
        db.close()
    assert (code, err) == (130, "bbv: interrupted\n"), "Ctrl-C ends it: one line, 130"
    assert lines == [
        f"{_local(NOW - timedelta(days=2))}  gate  hold  by ops@desk (api)",
        f"{_local(NOW)}  quay  goto 3  by ops@desk (api)",
        f"{_local(later)}  gate  stop  by ops@desk (api)",
    ], "the last entries oldest first, then the new one, once"
    assert clock.slept == [1.0, 1.0, 1.0], "one read a second"


def test_follow_prints_a_run_again_when_it_ends_and_json_lines_too(
    capsys: pytest.CaptureFixture[str], url: str
) -> None:
    import argparse

    from scheduler.cli.log import follow

    db = open_database(url)
    journal = Journal(db)
    (running,) = journal.runs(open_only=True)
    started: list[int] = []

    def ends() -> None:
        journal.end_run(running.id, outcome="completed", at=NOW + timedelta(minutes=5))
        started.append(
            journal.start_run(site="harbour-yard", kind="tour", name="walk", camera="gate", at=NOW)
        )

    args = argparse.Namespace(journal="runs", site=None, camera=None, open=False, json=True)
    capsys.readouterr()
    try:
        clock = _LandingClock([ends, lambda: None])
        follow(journal, args, [running], zone=UTC, clock=clock, interval=0.5, max_polls=2)
    finally:
        db.close()
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [(r["id"], r["ended_at"] is None) for r in rows] == [
        (running.id, True),
        (running.id, False),
        (started[0], True),
    ], "the open run, then the same run ended, then the new one; nothing twice after"
    assert clock.slept == [0.5, 0.5], "bounded by max_polls"


def test_follow_with_open_is_refused(capsys: pytest.CaptureFixture[str], url: str) -> None:
    code, lines, err = _log(capsys, url, "runs", "--open", "--follow")
    assert (code, lines) == (1, [])
    assert err.startswith("bbv: error: --open and --follow") and err.count("\n") == 1
