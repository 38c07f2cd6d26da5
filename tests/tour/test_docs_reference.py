"""docs/tours.md documents every key of every model a tour file reaches, with its type,
default and an example, and each of its YAML examples is a valid file."""

from __future__ import annotations

import re
import types
import typing
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from test_json_schema import schema_errors

from scheduler.cli import main
from scheduler.tour.fields import format_duration
from scheduler.tour.fileschema import TourFile
from scheduler.tour.loader import load_texts
from scheduler.tour.model import (
    Alarm,
    AlarmSource,
    AutopanStep,
    AuxStep,
    Bus,
    Camera,
    Defaults,
    GotoStep,
    LightsStep,
    Location,
    MaintenanceJob,
    MoveStep,
    Mqtt,
    MqttTls,
    PatrolStep,
    RelayJob,
    Site,
    Tour,
    WaitStep,
    WashStep,
    WiperStep,
)
from scheduler.tour.schedule import DateRange, Schedule, Window

ROOT = Path(__file__).resolve().parents[2]
DOC = (ROOT / "docs" / "tours.md").read_text()
SITE_TEXT = (ROOT / "tours" / "site.yaml").read_text()

# The headings under which each model's keys have their table rows, nearest first.
SECTIONS: dict[type[BaseModel], tuple[str, ...]] = {
    TourFile: ("Tour files",),
    Site: ("`site`",),
    Location: ("`location`",),
    Defaults: ("`defaults`",),
    Bus: ("`buses`",),
    Camera: ("`cameras`",),
    Mqtt: ("`mqtt`",),
    MqttTls: ("`tls`",),
    Tour: ("`tours`",),
    # A job takes every key of a tour; its own section lists those that differ.
    MaintenanceJob: ("`jobs`", "`tours`"),
    RelayJob: ("`relays`",),
    Alarm: ("`alarms`",),
    AlarmSource: ("`on`",),
    Schedule: ("`schedule`",),
    Window: ("`window`",),
    DateRange: ("`dates`",),
    GotoStep: ("`goto`",),
    PatrolStep: ("`patrol`",),
    AutopanStep: ("`autopan`",),
    MoveStep: ("`move`",),
    WashStep: ("`wash`",),
    WiperStep: ("`wiper`",),
    LightsStep: ("`lights`",),
    AuxStep: ("`aux`",),
    WaitStep: ("`wait`",),
}
# Fields a file never writes: a routine's name is the key above it.
UNWRITTEN = {(Tour, "name"), (MaintenanceJob, "name"), (RelayJob, "name"), (Alarm, "name")}


# --- reading the document ---------------------------------------------------------------


@dataclass
class Section:
    title: str
    rows: dict[str, list[str]] = field(default_factory=dict)


def _sections(text: str) -> dict[str, Section]:
    """Each heading's own table rows (up to the next heading), by heading text."""
    found: dict[str, Section] = {}
    current: Section | None = None
    fenced = False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
            continue
        if fenced:
            continue
        heading = re.match(r"#{1,6} (.+)", line)
        if heading:
            title = heading.group(1).strip()
            assert title not in found, f"two headings {title!r}"
            current = found[title] = Section(title)
            continue
        row = re.match(r"\| `([^`]+)` \|(.*)\|\s*$", line)
        if row and current is not None:
            current.rows[row.group(1)] = [cell.strip() for cell in row.group(2).split("|")]
    return found


DOCUMENTED = _sections(DOC)


def _code_blocks(text: str, language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```$", text, flags=re.MULTILINE | re.DOTALL)


# --- walking the models -----------------------------------------------------------------


def _models_in(annotation: object) -> list[type[BaseModel]]:
    """Every model class inside a type: unions, lists, dicts, ``Annotated`` members."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    out: list[type[BaseModel]] = []
    for arg in typing.get_args(annotation):
        if isinstance(arg, type | types.GenericAlias | types.UnionType) or typing.get_args(arg):
            out.extend(_models_in(arg))
    return out


def reachable(root: type[BaseModel]) -> list[type[BaseModel]]:
    seen: list[type[BaseModel]] = []
    todo = [root]
    while todo:
        model = todo.pop(0)
        if model in seen:
            continue
        seen.append(model)
        for info in model.model_fields.values():
            todo.extend(_models_in(info.annotation))
    return seen


MODELS = reachable(TourFile)
FIELDS = [
    (model, name, info)
    for model in MODELS
    for name, info in model.model_fields.items()
    if (model, name) not in UNWRITTEN
]


def key_of(name: str, info: FieldInfo) -> str:
    return info.alias or name


def written_default(info: FieldInfo) -> str | None:
    """How the table writes a field's default, where it is a plain value."""
    if info.is_required():
        return "required"
    value = info.default
    if info.default_factory is not None or value is None:
        return None  # said in words: "none", "the camera's transit", ...
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, timedelta):
        return f"`{format_duration(value)}`"
    if isinstance(value, int | str):
        return f"`{value}`" if value != "" else "empty"
    return None


def _row(model: type[BaseModel], key: str) -> list[str] | None:
    for title in SECTIONS[model]:
        section = DOCUMENTED.get(title)
        if section is not None and key in section.rows:
            return section.rows[key]
    return None


# --- the tests ----------------------------------------------------------------------------


def test_the_walk_finds_the_step_kinds_and_the_schedule() -> None:
    # The steps are members of an Annotated, tagged union; the walk must see through it.
    assert {GotoStep, MoveStep, WaitStep, AuxStep, Schedule, Window, DateRange} <= set(MODELS)


def test_every_model_a_file_reaches_has_a_section() -> None:
    assert set(MODELS) == set(SECTIONS), "map each new model to its heading in docs/tours.md"
    missing = [t for titles in SECTIONS.values() for t in titles if t not in DOCUMENTED]
    assert missing == []


def test_the_unwritten_fields_exist() -> None:
    for model, name in UNWRITTEN:
        assert name in model.model_fields, f"{model.__name__}.{name} is gone: drop it here"


@pytest.mark.parametrize(
    ("model", "name", "info"),
    FIELDS,
    ids=[f"{m.__name__}.{key_of(n, i)}" for m, n, i in FIELDS],
)
def test_every_key_has_a_row_with_type_default_and_example(
    model: type[BaseModel], name: str, info: FieldInfo
) -> None:
    key = key_of(name, info)
    row = _row(model, key)
    assert row is not None, f"`{key}` of {model.__name__} has no row under {SECTIONS[model]}"
    assert len(row) == 4 and all(row), f"`{key}`: type | default | example | meaning: {row}"
    _kind, default, example, _meaning = row
    assert f"`{key}:" in example, f"`{key}`: the example writes the key: {example}"
    wanted = written_default(info)
    if wanted is not None:
        assert wanted in default, f"`{key}` of {model.__name__}: default {default!r}, not {wanted}"


YAML_BLOCKS = _code_blocks(DOC, "yaml")


def test_the_document_has_examples() -> None:
    assert len(YAML_BLOCKS) >= 5


@pytest.mark.parametrize("text", YAML_BLOCKS, ids=[b.split("\n", 1)[0] for b in YAML_BLOCKS])
def test_every_yaml_example_is_a_valid_file(text: str) -> None:
    # Examples without a site: run on the example site's cameras; the calendar checks
    # (overlaps, relay on-times, bus load) run too.
    files = {"example.yaml": text}
    if not text.startswith("site:"):
        files = {"site.yaml": SITE_TEXT, **files}
    load_texts(files, now=datetime(2026, 1, 5, 12, tzinfo=UTC))
    assert schema_errors(text) == []


def test_the_modeline_is_the_one_the_command_prints(capsys: pytest.CaptureFixture[str]) -> None:
    main(["tour", "schema", "--help"])
    help_text = capsys.readouterr().out
    modeline = "# yaml-language-server: $schema=bbv-tours.schema.json"
    assert modeline in _code_blocks(DOC, "text")[0]
    assert modeline in help_text
    assert "bbv tour schema > bbv-tours.schema.json" in _code_blocks(DOC, "sh")[0]
