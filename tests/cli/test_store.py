"""``bbv db`` and ``bbv tour apply/list/show/...`` in-process, on a SQLite file."""

from __future__ import annotations

import json
import shutil
import sqlite3
from collections.abc import Callable
from functools import partial
from pathlib import Path

import pytest

import scheduler.store
from scheduler.cli import main
from scheduler.store import open_database
from scheduler.store.schema import HEAD_REVISION as HEAD

TOURS = Path(__file__).resolve().parents[2] / "tours"

Run = Callable[..., tuple[int, str, str]]


@pytest.fixture
def db_file(tmp_path: Path) -> Path:
    return tmp_path / "cli.sqlite"


@pytest.fixture
def bbv(db_file: Path, capsys: pytest.CaptureFixture[str]) -> Run:
    """Run ``bbv ARGS --db <tmp file>``; returns (exit code, stdout, stderr)."""

    def run(*args: str, db: str | None = None) -> tuple[int, str, str]:
        code = main([*args, "--db", db or f"sqlite:///{db_file}"])
        out, err = capsys.readouterr()
        return code, out, err

    return run


@pytest.fixture
def tours(tmp_path: Path) -> Path:
    """A copy of the example tours, free to edit."""
    assert any(TOURS.glob("*.yaml")), "tours/ holds the example site"
    return Path(shutil.copytree(TOURS, tmp_path / "tours"))


def _revisions(bbv: Run) -> dict[str, int]:
    code, out, _ = bbv("tour", "list", "--json")
    assert code == 0
    return {row["name"]: row["revision"] for row in map(json.loads, out.splitlines())}


# --- bbv db ----------------------------------------------------------------------------


def test_db_current_upgrade_and_downgrade(bbv: Run, db_file: Path) -> None:
    code, out, _ = bbv("db", "current")
    assert (code, out) == (
        0,
        f"sqlite:///{db_file}: no database there (nothing stored yet; head {HEAD})\n",
    )
    assert not db_file.exists(), "asking made no database"
    assert (
        bbv("db", "upgrade")[1] == f"sqlite:///{db_file}: upgraded from revision none to {HEAD}\n"
    )
    assert bbv("db", "upgrade")[1] == f"sqlite:///{db_file}: already at revision {HEAD}\n"
    code, out, _ = bbv("db", "current", "--json")
    assert json.loads(out) == {
        "url": f"sqlite:///{db_file}",
        "current": HEAD,
        "head": HEAD,
        "status": "up to date",
    }
    code, _, err = bbv("db", "downgrade", "base")
    assert (code, err) == (
        1,
        "bbv: error: a downgrade drops tables and the data in them; add --yes to go ahead\n",
    )
    code, out, _ = bbv("db", "downgrade", "base", "--yes")
    assert (code, out) == (
        0,
        f"sqlite:///{db_file}: downgraded from revision {HEAD} to none (empty)\n",
    )


def test_db_targets_that_cannot_be_reached_say_so(bbv: Run, db_file: Path) -> None:
    bbv("db", "upgrade")
    url = f"sqlite:///{db_file}"
    cases = [
        (
            ("db", "downgrade", "0006", "--yes"),
            "bbv: error: no schema revision '0006': this bbv knows 0001, 0002, 0003, 0004, 0005; "
            "give one of them, -1 (one down) or base (empty)\n",
        ),
        (
            ("db", "upgrade", "0007"),
            "bbv: error: no schema revision '0007': this bbv knows 0001, 0002, 0003, 0004, 0005; "
            "give one of them, +1 (one up) or head (the newest)\n",
        ),
        (
            ("db", "downgrade", "-6", "--yes"),
            f"bbv: error: database {url}: cannot move -6 revisions from where it stands "
            "(`bbv db current` shows it)\n",
        ),
        (
            ("db", "upgrade", "+1"),
            f"bbv: error: database {url}: cannot move +1 revisions from where it stands "
            "(`bbv db current` shows it)\n",
        ),
    ]
    for args, message in cases:
        assert bbv(*args) == (1, "", message), args
    assert bbv("db", "downgrade", HEAD, "--yes") == (
        0,
        f"{url}: already at revision {HEAD}\n",
        "",
    )
    assert bbv("db", "current")[1] == f"{url}: revision {HEAD} (up to date; head {HEAD})\n"


def test_a_database_newer_than_this_bbv_is_refused(bbv: Run, db_file: Path) -> None:
    bbv("db", "upgrade")
    with sqlite3.connect(db_file) as connection:
        connection.execute("UPDATE alembic_version SET version_num = 'abcdef123456'")
    code, out, err = bbv("tour", "list")
    assert (code, out) == (1, "")
    assert err.startswith(
        f"bbv: error: database sqlite:///{db_file} has schema revision "
        "abcdef123456, newer than this bbv"
    )
    assert err.count("\n") == 1


# --- apply ----------------------------------------------------------------------------


def test_apply_creates_then_finds_nothing_to_change(bbv: Run, tours: Path, db_file: Path) -> None:
    code, out, _ = bbv("tour", "apply", str(tours), "--dry-run")
    assert code == 0
    assert (
        out.splitlines()[-1]
        == "dry run: nothing written: 10 created, 0 changed, 0 unchanged, 0 pruned"
    )
    assert not db_file.exists(), "a dry run makes no database"
    code, _, err = bbv("tour", "list")
    assert code == 1 and err.startswith(f"bbv: error: no bbv database at sqlite:///{db_file}")
    assert not db_file.exists(), "nor does a listing"
    code, out, _ = bbv("tour", "apply", str(tours))
    assert (code, out.splitlines()[-1]) == (
        0,
        "applied: 10 created, 0 changed, 0 unchanged, 0 pruned",
    )
    assert out.splitlines()[0].split() == ["created", "site", "harbour-yard", "revision", "1"]
    code, out, _ = bbv("tour", "apply", str(tours))
    assert out.splitlines()[-1] == "applied: 0 created, 0 changed, 10 unchanged, 0 pruned"


def test_tour_files_without_a_site_use_the_stored_site(
    bbv: Run, tours: Path, tmp_path: Path
) -> None:
    night = str(tours / "night.yaml")
    code, _, err = bbv("tour", "apply", night)
    assert (code, err.splitlines()[0]) == (
        1,
        f"{night}: no site found; one file needs a top-level site: (see tours/site.yaml)",
    )
    bbv("tour", "apply", str(tours / "site.yaml"))
    code, out, _ = bbv("tour", "apply", night)
    assert (code, out.splitlines()) == (
        0,
        [
            "created    tour  night-perimeter  revision 1",
            "unchanged  site  harbour-yard     revision 1",
            "applied: 1 created, 0 changed, 1 unchanged, 0 pruned",
        ],
    )
    # Checked against the stored site, with the typo's nearest camera from it.
    extra = tmp_path / "extra.yaml"
    extra.write_text(
        "tours:\n  extra:\n    cameras: [quay, gaet]\n"
        '    schedule: {window: {from: "12:00", to: "13:00"}}\n    steps: [{goto: 4}]\n'
    )
    code, _, err = bbv("tour", "apply", str(extra))
    assert (code, err.splitlines()) == (
        1,
        [
            f"{extra}:3:21: tours.extra.cameras[1]: no camera 'gaet' on site harbour-yard; "
            "did you mean 'gate'?",
            "bbv: error: 1 problem; nothing applied",
        ],
    )
    assert _revisions(bbv) == {"harbour-yard": 1, "night-perimeter": 1}


def test_a_change_is_shown_with_its_diff(bbv: Run, tours: Path) -> None:
    bbv("tour", "apply", str(tours))
    night = tours / "night.yaml"
    night.write_text(night.read_text().replace("dwell: 12s", "dwell: 14s", 1))
    code, out, _ = bbv("tour", "apply", str(tours))
    assert code == 0
    lines = out.splitlines()
    changed = next(i for i, line in enumerate(lines) if line.startswith("changed"))
    assert lines[changed].split() == [
        "changed",
        "tour",
        "night-perimeter",
        "revision",
        "1",
        "->",
        "2",
    ]
    assert lines[changed + 1].strip() == '~ steps[0].dwell: "12s" -> "14s"'


def test_a_bad_file_among_good_ones_changes_nothing(bbv: Run, tours: Path) -> None:
    bbv("tour", "apply", str(tours))
    before = _revisions(bbv)
    night = tours / "night.yaml"
    night.write_text(night.read_text().replace("dwell: 12s", "dwell: 13s", 1))
    (tours / "zz-bad.yaml").write_text(
        "tours:\n  broken:\n    cameras: [gaet]\n    schedule: {window: {from: dusk, to: dawn}}\n"
        "    steps:\n      - goto: 3\n"
    )
    code, out, err = bbv("tour", "apply", str(tours))
    assert (code, out) == (1, "")
    lines = err.splitlines()
    assert lines[0].startswith(f"{tours / 'zz-bad.yaml'}:3:")
    assert "gaet" in lines[0]
    assert lines[-1].startswith("bbv: error: ") and lines[-1].endswith("nothing applied")
    assert _revisions(bbv) == before


def test_prune_removes_what_the_files_dropped(bbv: Run, tours: Path) -> None:
    bbv("tour", "apply", str(tours))
    (tours / "lights.yaml").unlink()
    code, out, _ = bbv("tour", "apply", str(tours))
    assert out.splitlines()[-1].endswith(" 0 pruned")
    code, out, _ = bbv("tour", "apply", str(tours), "--prune", "--json")
    assert code == 0
    pruned = [row for row in map(json.loads, out.splitlines()) if row["action"] == "pruned"]
    assert pruned and all(row["dry_run"] is False for row in pruned)
    assert not {row["name"] for row in pruned} & set(_revisions(bbv))


# --- list, show, enable/disable, history, rollback, delete, export ------------------------


def test_list_shows_a_table_and_json_lines(bbv: Run, tours: Path, db_file: Path) -> None:
    open_database(f"sqlite:///{db_file}").close()  # a database with nothing stored
    code, out, _ = bbv("tour", "list")
    assert (code, out) == (0, "nothing stored yet: bbv tour apply PATH...\n")
    bbv("tour", "apply", str(tours))
    code, out, _ = bbv("tour", "list")
    header = out.splitlines()[0].split()
    assert header == ["NAME", "KIND", "CAMERAS", "SCHEDULE", "NEXT", "RUN", "ENABLED", "REV"]
    assert "night-perimeter" in out
    code, out, _ = bbv("tour", "list", "--kind", "job", "--json")
    rows = [json.loads(line) for line in out.splitlines()]
    assert rows and {row["kind"] for row in rows} == {"job"}
    assert all(row["next_run"] for row in rows), "every enabled job has a next run"
    assert "document" not in rows[0]
    assert {row["name"] for row in rows} == {"wiper-sweep", "nightly-wash"}
    code, out, _ = bbv("tour", "list", "--kind", "relay", "--json")
    relays = {(r["kind"], r["name"]) for r in map(json.loads, out.splitlines())}
    assert relays == {("relay", "yard-lights"), ("relay", "workshop-flood")}, "a relay is a relay"


def test_show_of_a_set_that_no_longer_validates_prints_the_stored_fields(
    bbv: Run, db_file: Path
) -> None:
    # Stored by a repository without the tour loader: a tour on a site that never was.
    from scheduler.store import Spec, TourRepository, open_database

    document = {
        "name": "orphan",
        "cameras": ["gate"],
        "schedule": {"window": {"from": "22:00", "to": "06:00"}, "at": None, "except": []},
        "steps": [{"goto": 1}],
    }
    with open_database(f"sqlite:///{db_file}") as db:
        repo = TourRepository(db, validator=None, next_runs=None)
        repo.apply([Spec("tour", "orphan", document, ["gate"], "")], changed_by="test")
    code, out, _ = bbv("tour", "show", "orphan")
    assert code == 0
    lines = out.splitlines()
    at = lines.index("  document:")
    assert lines[at + 1 :] == [
        "    cameras:",
        "    - gate",
        "    name: orphan",
        "    schedule:",
        "      window:",
        "        from: 22:00",
        "        to: 06:00",
        "    steps:",
        "    - goto: 1",
    ]


def test_show_enable_disable_history_rollback_delete(bbv: Run, tours: Path) -> None:
    bbv("tour", "apply", str(tours))
    code, out, _ = bbv("tour", "show", "night-perimeter")
    assert out.splitlines()[0] == "tour night-perimeter: revision 1, enabled"
    assert "  document:" in out and "    steps:" in out
    # The document as it is written in a file (and as export writes it), not the
    # stored form with every default spelled out.
    lines = out.splitlines()
    at = lines.index("  document:")
    assert lines[at + 1 : at + 9] == [
        "    tours:",
        "      night-perimeter:",
        "        description: perimeter walk from dusk to dawn",
        "        cameras: [gate, quay, pontoon]",
        "        schedule: {window: {from: dusk, to: dawn}}",
        "        priority: 10",
        "        jitter: 2s",
        "        stagger: 5s",
    ]
    assert "null" not in out and "random: false" not in out
    assert (
        bbv("tour", "disable", "night-perimeter")[1]
        == "disabled tour night-perimeter (revision 2)\n"
    )
    assert bbv("tour", "disable", "night-perimeter")[1] == (
        "tour night-perimeter was already disabled (revision 2)\n"
    )
    assert json.loads(bbv("tour", "show", "night-perimeter", "--json")[1])["enabled"] is False
    assert (
        bbv("tour", "enable", "night-perimeter")[1] == "enabled tour night-perimeter (revision 3)\n"
    )
    code, out, _ = bbv("tour", "rollback", "night-perimeter", "--to", "2")
    assert out == "rolled tour night-perimeter back to revision 2: now revision 4\n"
    code, out, _ = bbv("tour", "history", "night-perimeter")
    actions = [line.split()[:2] for line in out.splitlines() if not line.startswith(" " * 6)]
    assert actions == [["1", "create"], ["2", "disable"], ["3", "enable"], ["4", "rollback"]]
    assert "(rolled back to revision 2)" in out.splitlines()[-1]
    code, out, _ = bbv("tour", "delete", "wiper-sweep")
    assert code == 0
    assert out == (
        "deleted job wiper-sweep as revision 2; "
        "`bbv tour rollback wiper-sweep --to 1` restores it\n"
    )
    assert "wiper-sweep" not in _revisions(bbv)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ("tour", "show", "night-perimiter"),
            "no tour, job or site named 'night-perimiter'; did you mean 'night-perimeter'?",
        ),
        (
            ("tour", "rollback", "night-perimeter", "--to", "9"),
            "tour night-perimeter has no revision 9 (it has revisions 1)",
        ),
        (("tour", "disable", "harbour-yard"), "site harbour-yard cannot be disabled"),
    ],
    ids=["a typo gets a suggestion", "a revision that never was", "sites have no switch"],
)
def test_mistakes_get_one_clear_line(
    bbv: Run, tours: Path, args: tuple[str, ...], message: str
) -> None:
    bbv("tour", "apply", str(tours))
    code, out, err = bbv(*args)
    assert (code, out) == (1, "")
    assert err.startswith(f"bbv: error: {message}")
    assert err.count("\n") == 1


def test_export_then_apply_changes_nothing(bbv: Run, tours: Path, tmp_path: Path) -> None:
    bbv("tour", "apply", str(tours))
    bbv("tour", "disable", "day-watch")
    code, out, _ = bbv("tour", "export")
    assert out.startswith("# disabled in the database: day-watch\nsite:\n")
    exported = tmp_path / "export.yaml"
    exported.write_text(out)
    code, out, _ = bbv("tour", "apply", str(exported))
    assert out.splitlines()[-1] == "applied: 0 created, 0 changed, 10 unchanged, 0 pruned"
    code, out, _ = bbv("tour", "export", "night-perimeter")
    one = tmp_path / "one.yaml"
    one.write_text(out)
    code, out, _ = bbv("tour", "apply", str(one))
    assert (code, out.splitlines()[-1]) == (
        0,
        "applied: 0 created, 0 changed, 2 unchanged, 0 pruned",
    )


# --- a database that is not there -------------------------------------------------------


def test_a_dead_database_gives_one_line(bbv: Run) -> None:
    code, out, err = bbv("tour", "list", db="postgresql+psycopg://postgres:pw@127.0.0.1:1/test")
    assert (code, out) == (1, "")
    assert err.startswith(
        "bbv: error: database postgresql+psycopg://postgres:***@127.0.0.1:1/test is unavailable: "
    )
    assert err.count("\n") == 1 and "pw@" not in err


@pytest.mark.slow
def test_a_locked_database_gives_one_line_and_writes_nothing(
    bbv: Run, tours: Path, db_file: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bbv("tour", "apply", str(tours))
    night = tours / "night.yaml"
    night.write_text(night.read_text().replace("dwell: 12s", "dwell: 13s", 1))
    monkeypatch.setattr(
        scheduler.store, "open_database", partial(scheduler.store.open_database, busy_timeout=0.2)
    )
    holder = sqlite3.connect(db_file, isolation_level=None)
    holder.execute("BEGIN IMMEDIATE")
    try:
        code, out, err = bbv("tour", "apply", str(tours))
    finally:
        holder.rollback()
        holder.close()
    assert (code, out) == (1, "")
    assert err.startswith(f"bbv: error: database sqlite:///{db_file} is locked by another writer")
    assert _revisions(bbv)["night-perimeter"] == 1


# --- exit codes and JSON of the commands that change something ------------------------


def test_apply_exit_code_tells_changed_from_nothing_to_do(
    bbv: Run, tours: Path, db_file: Path
) -> None:
    assert bbv("tour", "apply", str(tours), "--dry-run", "--exit-code")[0] == 3, "would create"
    assert not db_file.exists(), "a dry run with --exit-code still writes nothing"
    assert bbv("tour", "apply", str(tours), "--exit-code")[0] == 3, "created"
    assert bbv("tour", "apply", str(tours), "--exit-code")[0] == 0, "nothing to do"
    assert bbv("tour", "apply", str(tours), "--dry-run", "--exit-code")[0] == 0
    night = tours / "night.yaml"
    night.write_text(night.read_text().replace("stagger: 5s", "stagger: 6s"))
    assert bbv("tour", "apply", str(tours), "--dry-run")[0] == 0, "without it: 0 as before"
    assert bbv("tour", "apply", str(tours), "--exit-code", "--json")[0] == 3, "changed"
    (tours / "broken.yaml").write_text("tours: {bad: {cameras: [nowhere]}}\n")
    assert bbv("tour", "apply", str(tours), "--exit-code")[0] == 1, "problems stay 1"


def test_every_changing_command_has_one_json_object(bbv: Run, tours: Path) -> None:
    def one(*args: str) -> dict[str, object]:
        code, out, err = bbv(*args, "--json")
        assert (code, err) == (0, ""), args
        (line,) = out.splitlines()
        value: dict[str, object] = json.loads(line)
        return value

    up = one("db", "upgrade")
    assert (up["before"], up["after"], up["changed"]) == (None, HEAD, True)
    assert one("db", "upgrade")["changed"] is False
    bbv("tour", "apply", str(tours))
    off = one("tour", "disable", "night-perimeter")
    assert (off["action"], off["enabled"], off["revision"], off["changed"]) == (
        "disable",
        False,
        2,
        True,
    )
    assert one("tour", "disable", "night-perimeter")["changed"] is False
    assert one("tour", "enable", "night-perimeter")["enabled"] is True
    back = one("tour", "rollback", "night-perimeter", "--to", "2")
    assert (back["action"], back["to"], back["revision"], back["changed"]) == (
        "rollback",
        2,
        4,
        True,
    )
    gone = one("tour", "delete", "wiper-sweep")
    assert (gone["action"], gone["kind"], gone["name"], gone["revision"]) == (
        "delete",
        "job",
        "wiper-sweep",
        2,
    )
    down = one("db", "downgrade", "base", "--yes")
    assert (down["before"], down["after"], down["changed"]) == (HEAD, None, True)


def test_list_show_history_print_times_in_utc_when_asked(bbv: Run, tours: Path) -> None:
    bbv("tour", "apply", str(tours))
    for args in (("tour", "show", "night-perimeter"), ("tour", "history", "night-perimeter")):
        local, utc = bbv(*args)[1], bbv(*args, "--utc")[1]
        assert " GMT " in local or " BST " in local, "the example site keeps London time"
        assert " UTC " in utc and " GMT " not in utc and " BST " not in utc
        assert "Europe/London" not in local
