"""``bbv schedule`` in-process: lines, JSON lines, --from forms and one-line errors."""

from __future__ import annotations

import json
import shutil
from datetime import UTC, datetime
from pathlib import Path

import pytest

from scheduler.cli import main
from scheduler.cli.schedule import parse_when
from scheduler.errors import UsageError
from scheduler.store import open_database
from scheduler.tour.schedule import Place

SITE = "site: {timezone: Europe/London, latitude: 51.5, longitude: -0.12}\n"
TOURS = Path(__file__).resolve().parents[2] / "tours"
LONDON = Place(timezone="Europe/London", latitude=51.5, longitude=-0.12)


def write(tmp_path: Path, text: str, name: str = "plan.yaml") -> str:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return str(path)


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, list[str], list[str]]:
    code = main(["schedule", *argv])
    out, err = capsys.readouterr()
    return code, out.splitlines(), err.splitlines()


PLAN = (
    SITE
    + """\
schedules:
  night-perimeter: {window: {from: "22:00", to: "06:00"}, days: mon-fri}
  wash: {cron: "0 3 * * *", except: [2026-10-26]}
  repeat: {at: "01:30"}
"""
)


def test_lines_in_time_order_across_the_autumn_change(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Friday 2026-10-23 22:00 starts a window; 10-25 is the repeat day; 10-26 is excluded.
    path = write(tmp_path, PLAN)
    code, out, err = run(capsys, path, "--from", "2026-10-24T23:00", "--count", "2")
    assert (code, err) == (0, [])
    assert out == [
        "2026-10-25 01:30 BST  repeat           schedule, fires (at 01:30)",
        "2026-10-25 03:00 GMT  wash             "
        "schedule, fires (cron '0 3 * * *' except 2026-10-26)",
        "2026-10-26 01:30 GMT  repeat           schedule, fires (at 01:30)",
        "2026-10-26 22:00 GMT  night-perimeter  schedule, window until 06:00 GMT",
        "2026-10-27 03:00 GMT  wash             "
        "schedule, fires (cron '0 3 * * *' except 2026-10-26)",
        "2026-10-27 22:00 GMT  night-perimeter  schedule, window until 06:00 GMT",
    ]


def test_utc_lists_the_same_occurrences_in_utc(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write(tmp_path, PLAN)
    code, out, _ = run(capsys, path, "--from", "2026-07-01", "--count", "1", "--utc")
    assert code == 0
    assert out[:2] == [
        "2026-06-30 21:00 UTC  night-perimeter  schedule, window until 05:00 UTC, open",
        "2026-07-01 00:30 UTC  repeat           schedule, fires (at 01:30)",
    ], "22:00 to 06:00 BST and 01:30 BST, an hour earlier in UTC"


def test_open_window_comes_first_and_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write(tmp_path, SITE + 'schedules:\n  night: {window: {from: "22:00", to: "06:00"}}\n')
    code, out, _ = run(capsys, path, "--from", "2026-01-06T03:00", "--count", "1")
    assert code == 0
    assert out == ["2026-01-05 22:00 GMT  night  schedule, window until 06:00 GMT, open"]


def test_json_lines(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, PLAN)
    code, out, _ = run(capsys, path, "--from", "2026-10-25", "--count", "1", "--json")
    assert code == 0
    rows = [json.loads(line) for line in out]
    assert [r["name"] for r in rows] == ["repeat", "wash", "night-perimeter"]
    repeat, wash, night = rows
    assert repeat == {
        "name": "repeat",
        "kind": "schedule",
        "type": "trigger",
        "start": "2026-10-25T01:30:00+01:00",
        "end": None,
        "start_utc": "2026-10-25T00:30:00Z",
        "end_utc": None,
        "timezone": "Europe/London",
        "open": False,
        "schedule": "at 01:30",
    }
    assert wash["start_utc"] == "2026-10-25T03:00:00Z"
    assert night["type"] == "window"
    assert (night["start"], night["end"]) == (
        "2026-10-26T22:00:00+00:00",
        "2026-10-27T06:00:00+00:00",
    )


def test_a_schedule_that_never_fires_is_reported(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = SITE + 'schedules:\n  old: {at: "12:00", dates: {to: 2025-01-01}}\n'
    code, out, _ = run(capsys, write(tmp_path, text), "--from", "2026-01-01")
    assert code == 0
    assert out == ["old: no occurrence in the 732 days from --from"]


@pytest.mark.parametrize(
    ("text", "expected", "reason"),
    [
        ("2026-12-24", datetime(2026, 12, 24, 0, tzinfo=UTC), "a date is local midnight"),
        ("2026-07-24", datetime(2026, 7, 23, 23, tzinfo=UTC), "local midnight in BST"),
        ("2026-07-24T22:00", datetime(2026, 7, 24, 21, tzinfo=UTC), "a naive time is local"),
        ("2026-07-24 22:00", datetime(2026, 7, 24, 21, tzinfo=UTC), "a space works too"),
        ("2026-07-24T22:00Z", datetime(2026, 7, 24, 22, tzinfo=UTC), "an instant stays"),
        ("2026-07-24T22:00+02:00", datetime(2026, 7, 24, 20, tzinfo=UTC), "any offset"),
        ("2026-03-29T01:30", datetime(2026, 3, 29, 1, tzinfo=UTC), "a gap time: transition"),
        (" NOW ", datetime(2026, 5, 1, 12, tzinfo=UTC), "now, from the clock"),
    ],
)
def test_parse_when(text: str, expected: datetime, reason: str) -> None:
    now = datetime(2026, 5, 1, 12, tzinfo=UTC)
    assert parse_when(text, LONDON, now=now) == expected, reason


@pytest.mark.parametrize("text", ["tomorrow", "2026-13-01", "24/12/2026", ""])
def test_parse_when_refuses(text: str) -> None:
    with pytest.raises(UsageError, match="--from"):
        parse_when(text, LONDON)


@pytest.mark.parametrize("text", ["9999-12-31", "0001-01-01T00:00Z", "1899-12-31 23:00"])
def test_parse_when_refuses_times_the_calendar_cannot_reach(text: str) -> None:
    # Searches look two years on and local times need a day's slack: both ends overflow.
    with pytest.raises(UsageError) as caught:
        parse_when(text, LONDON, option="--at")
    assert str(caught.value) == f"--at {text!r}: give a time in 1900-9990"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--from", "tomorrow"], "bbv: error: --from 'tomorrow': give now, a date (2026-12-24)"),
        (["--count", "0"], "bbv: error: --count must be 1-1000, got '0'"),
        (["--count", "many"], "bbv: error: --count must be 1-1000, got 'many'"),
    ],
)
def test_bad_arguments_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    code, out, err = run(capsys, write(tmp_path, PLAN), *argv)
    assert (code, out, len(err)) == (1, [], 1)
    assert err[0].startswith(message)


def test_missing_path(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(capsys, str(tmp_path / "nope.yaml"))
    assert code == 1
    assert err == [f"bbv: error: {tmp_path / 'nope.yaml'}: no such file or directory"]


def test_every_problem_with_file_line_and_column(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (
        "site: {timezone: Europe/Londn, latitude: 51.5, longitude: -0.12}\n"
        "schedules:\n"
        '  a: {window: {from: "25:00", to: "06:00"}}\n'
        "  b:\n"
        "    at: dusc\n"
    )
    path = write(tmp_path, text)
    code, out, err = run(capsys, path)
    assert (code, out) == (1, [])
    assert err == [
        f"bbv: error: {path}:1:18: site.timezone: unknown time zone 'Europe/Londn' "
        "(did you mean 'Europe/London'?); use an IANA name such as Europe/London",
        f"bbv: error: {path}:3:22: schedules.a.window.from: '25:00' is out of range: "
        "hours are 00-23, minutes and seconds 00-59",
        f"bbv: error: {path}:5:9: schedules.b.at.0: unknown sun event 'dusc' "
        "(did you mean 'dusk'?); write a time of day as HH:MM (00:00-23:59) or a sun event "
        "(sunrise, sunset, dawn, dusk) with an optional offset such as dusk+15m",
    ]


def test_yaml_syntax_error_is_located(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, SITE + "schedules: {a: [\n")
    code, _, err = run(capsys, path)
    assert code == 1 and len(err) == 1
    assert err[0].startswith(f"bbv: error: {path}:")


def test_directory_of_schedule_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write(tmp_path, SITE + 'schedules:\n  a: {at: "12:00"}\n', "one.yaml")
    write(tmp_path, 'schedules:\n  b: {at: "13:00"}\n', "two.yml")
    code, out, _ = run(capsys, str(tmp_path), "--from", "2026-01-05", "--count", "1")
    assert code == 0
    assert [line.split()[3] for line in out] == ["a", "b"]


def test_help_teaches(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["schedule", "--help"]) == 0
    text = capsys.readouterr().out
    assert "--from 2026-12-24" in text
    assert "dusk+15m" in text


def test_site_and_tour_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    site = """\
site:
  name: harbour
  timezone: Europe/London
  location: {latitude: 51.5, longitude: -0.12}
  buses:
    main: {port: "sim://main", baud: 9600}
  cameras:
    gate: {address: 1, home: 1}
tours:
  night:
    cameras: [gate]
    schedule: {window: {from: "22:00", to: "06:00"}}
    steps:
      - goto: 3
        dwell: 10s
"""
    path = write(tmp_path, site)
    code, out, err = run(capsys, path, "--from", "2026-01-05T12:00", "--count", "1")
    assert (code, err) == (0, [])
    assert out == ["2026-01-05 22:00 GMT  night  tour, window until 06:00 GMT"]


# --- against the database ------------------------------------------------------------


@pytest.fixture(scope="module")
def applied(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A SQLite file holding the example site, applied once for the module."""
    db = tmp_path_factory.mktemp("store") / "site.sqlite"
    assert main(["tour", "apply", str(TOURS), "--db", f"sqlite:///{db}"]) == 0
    return db


@pytest.fixture
def stored(applied: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> str:
    """The URL of a copy of ``applied`` that a test may change."""
    copy = tmp_path / "site.sqlite"
    shutil.copyfile(applied, copy)
    capsys.readouterr()  # the apply report, if it was printed in this test's capture
    return f"sqlite:///{copy}"


def _names(lines: list[str]) -> list[str]:
    return [line.split()[3] for line in lines]  # date, time, zone, name


def test_without_path_the_database_is_read(stored: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(capsys, "--db", stored, "--from", "2026-12-24", "--count", "1")
    assert (code, err) == (0, [])
    # What the files say, because the files are what was applied.
    assert out == run(capsys, str(TOURS), "--from", "2026-12-24", "--count", "1")[1]
    assert sorted(_names(out)) == [
        "day-watch",
        "night-perimeter",
        "nightly-wash",
        "pontoon-sweep",
        "wiper-sweep",
        "workshop-flood",
        "yard-lights",
    ]
    by_name = {line.split()[3]: line.split() for line in out}
    assert by_name["wiper-sweep"][:2] == ["2026-12-24", "00:00"]
    assert by_name["nightly-wash"][:2] == ["2026-12-24", "03:20"]
    assert by_name["workshop-flood"][:2] == ["2026-12-24", "17:30"]  # a Thursday
    assert by_name["night-perimeter"][-1] == "open"  # the night of the 23rd, still running


def test_a_disabled_tour_is_not_listed(stored: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tour", "disable", "night-perimeter", "--db", stored]) == 0
    capsys.readouterr()
    code, out, _ = run(capsys, "--db", stored, "--from", "2026-12-24", "--count", "1")
    assert code == 0
    assert "night-perimeter" not in _names(out)
    assert "yard-lights" in _names(out)


def test_database_json_lines(stored: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "--db", stored, "--from", "2026-12-24", "--count", "1", "--json")
    assert code == 0
    kinds = {row["name"]: row["kind"] for row in map(json.loads, out)}
    assert (kinds["night-perimeter"], kinds["nightly-wash"], kinds["yard-lights"]) == (
        "tour",
        "job",
        "relay",
    )


def test_an_empty_database_says_how_to_fill_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    url = f"sqlite:///{tmp_path / 'empty.sqlite'}"
    code, out, err = run(capsys, "--db", url)
    assert (code, out) == (1, [])
    assert err[0].startswith(f"bbv: error: no bbv database at {url} (there is no such file)")
    assert not (tmp_path / "empty.sqlite").exists(), "asking made no database"
    open_database(url).close()
    code, out, err = run(capsys, "--db", url)
    assert (code, out) == (1, [])
    assert err == [
        f"bbv: error: {url} holds no site yet: apply one with `bbv tour apply tours/`, "
        "or give PATHs to read files"
    ]


def test_a_site_with_nothing_enabled(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    url = f"sqlite:///{tmp_path / 'site.sqlite'}"
    assert main(["tour", "apply", str(TOURS / "site.yaml"), "--db", url]) == 0
    capsys.readouterr()
    code, out, _ = run(capsys, "--db", url)
    assert (code, out) == (
        0,
        [f"{url}: no enabled tours or jobs (bbv tour apply PATH..., bbv tour enable NAME)"],
    )


def test_path_and_db_together_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = run(capsys, write(tmp_path, PLAN), "--db", "sqlite:///unused.sqlite")
    assert (code, out) == (1, [])
    assert err == [
        "bbv: error: --db reads the database; give it without PATH, or PATH without --db"
    ]
    assert not Path("unused.sqlite").exists()
