"""``bbv tour schema``, run in-process."""

from __future__ import annotations

import json

import pytest

from scheduler.cli import main
from scheduler.tour.fileschema import SCHEMA_DIALECT, file_schema


def test_schema_prints_the_file_schema_as_json(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["tour", "schema"])
    out, err = capsys.readouterr()
    assert (code, err) == (0, "")
    printed = json.loads(out)
    assert printed == file_schema()
    assert printed["$schema"] == SCHEMA_DIALECT
    assert set(printed["properties"]) == {"site", "tours", "jobs", "relays", "alarms"}


def test_schema_help_shows_the_modeline(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["tour", "schema", "--help"])
    out, _ = capsys.readouterr()
    assert code == 0
    assert "# yaml-language-server: $schema=bbv-tours.schema.json" in out
    assert "bbv tour schema > bbv-tours.schema.json" in out


def test_schema_takes_no_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tour", "schema", "tours/"]) == 2
    assert "unrecognized arguments: tours/" in capsys.readouterr().err
