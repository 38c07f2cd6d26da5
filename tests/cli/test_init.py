"""``bbv init``: a starting site that validates as written, and never overwrites."""

from __future__ import annotations

from pathlib import Path

import pytest

from scheduler.cli import main
from scheduler.cli.init import STARTER_FILES


def test_the_starting_site_validates_as_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    site = tmp_path / "harbour"
    assert main(["init", str(site)]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in site.iterdir()) == sorted(STARTER_FILES)
    assert main(["tour", "validate", str(site)]) == 0
    out = capsys.readouterr().out
    # The brief's shape: one site, one bus on sim://main, two cameras, one tour.
    assert "1 site, 2 cameras, 1 tour, 0 jobs: valid" in out
    assert "port: sim://main" in (site / "site.yaml").read_text()
    assert "name: harbour" in (site / "site.yaml").read_text()


def test_the_starting_site_applies_and_stores_both_cameras(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    site, url = tmp_path / "site", f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    assert main(["init", str(site)]) == 0
    assert main(["tour", "apply", str(site), "--db", url]) == 0
    capsys.readouterr()
    assert main(["__complete", "cameras", "--db", url]) == 0
    assert capsys.readouterr().out.split() == ["entrance", "yard"]


def test_it_prints_the_next_commands_for_the_directory_given(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["init", "my site"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "wrote my site/site.yaml, my site/tours.yaml"
    commands = [line.split("#")[0].strip() for line in lines[2:]]
    # Quoted as a shell needs it: the lines are there to be pasted.
    assert commands == ["bbv tour validate 'my site'", "bbv tour apply 'my site'", "bbv run"]
    # A directory name that is no site name gives the fallback one.
    assert "name: my-site" in Path("my site", "site.yaml").read_text()


def test_name_and_timezone_options_are_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    site = tmp_path / "x"
    assert main(["init", str(site), "--name", "quay-side", "--timezone", "Europe/Berlin"]) == 0
    text = (site / "site.yaml").read_text()
    assert "name: quay-side" in text
    assert "timezone: Europe/Berlin" in text
    assert main(["tour", "validate", str(site)]) == 0


@pytest.mark.parametrize(
    ("existing", "why"),
    [
        ("site.yaml", "a site already there"),
        ("tours.yaml", "tours already there, even without a site"),
    ],
)
def test_it_overwrites_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], existing: str, why: str
) -> None:
    (tmp_path / existing).write_text("# mine\n")
    assert main(["init", str(tmp_path)]) == 1, why
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("bbv: error: ")
    assert "already exists" in err
    assert (tmp_path / existing).read_text() == "# mine\n"
    # All or nothing: the other file is not written either.
    assert sorted(p.name for p in tmp_path.iterdir()) == [existing]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--timezone", "Mars/Olympus"], "--timezone 'Mars/Olympus' is not a known time zone"),
        (["--name", "-bad name"], "--name '-bad name': a name is 1-64"),
    ],
)
def test_bad_options_are_one_line_and_write_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    site = tmp_path / "site"
    assert main(["init", str(site), *extra]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert message in err
    assert not site.exists()


def test_a_file_in_place_of_the_directory_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "site").write_text("")
    assert main(["init", str(tmp_path / "site")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "is not a directory" in err
