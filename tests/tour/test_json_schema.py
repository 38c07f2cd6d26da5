"""The JSON Schema of tour files: the example site matches it, and it judges values as
the loader does wherever a schema can (one row per rule, with why)."""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from scheduler.errors import ValidationError
from scheduler.tour.fileschema import SCHEMA_DIALECT, TourFile, file_schema
from scheduler.tour.loader import SECTIONS, load_texts
from scheduler.tour.yamlsource import parse_yaml

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "tours"
SITE_TEXT = (EXAMPLE / "site.yaml").read_text()
VALIDATOR = jsonschema.Draft202012Validator(file_schema())


def as_language_server_reads(value: object) -> object:
    """YAML data as a YAML 1.2 language server sees it: dates are text there."""
    if isinstance(value, Mapping):
        return {key: as_language_server_reads(item) for key, item in value.items()}
    if isinstance(value, list):
        return [as_language_server_reads(item) for item in value]
    if isinstance(value, dt.date):
        return value.isoformat()
    return value


def schema_errors(text: str) -> list[str]:
    data = as_language_server_reads(parse_yaml(text).data)
    return [
        f"{'.'.join(map(str, e.absolute_path))}: {e.message}" for e in VALIDATOR.iter_errors(data)
    ]


def loader_accepts(text: str) -> bool:
    files = {"t.yaml": text} if "site:" in text else {"site.yaml": SITE_TEXT, "t.yaml": text}
    try:
        load_texts(files)
    except ValidationError:
        return False
    return True


def tour(section: str = "tours", **written: str) -> str:
    """A file with one tour (or job, or relay) ``t``: ``written`` replaces or adds keys,
    each value YAML text; ``"-"`` leaves a key out."""
    base = {
        "tours": {
            "cameras": "[gate]",
            "schedule": "{window: {from: dusk, to: dawn}}",
            "steps": "[{goto: 3}]",
        },
        "jobs": {"cameras": "[gate]", "schedule": '{cron: "0 3 * * *"}', "steps": "[{wiper: 6s}]"},
        "relays": {
            "cameras": "[gate]",
            "aux": "lights",
            "schedule": "{window: {from: dusk, to: dawn}}",
        },
    }[section]
    keys = {key: value for key, value in {**base, **written}.items() if value != "-"}
    return f"{section}:\n  t:\n" + "".join(f"    {k}: {v}\n" for k, v in keys.items())


def site(**camera: str) -> str:
    """A one-camera site; ``camera`` replaces or adds keys of its camera, or, with a
    ``bus_`` prefix, of its bus (YAML text per value)."""
    cam = {k: v for k, v in camera.items() if not k.startswith("bus_")}
    cam = {"address": "1", "home": "1", **cam}
    bus = {"port": "sim://main", **{k[4:]: v for k, v in camera.items() if k.startswith("bus_")}}
    return (
        "site:\n  name: s\n  timezone: Europe/London\n"
        "  location: {latitude: 51.5, longitude: -0.12}\n"
        "  buses: {main: {" + ", ".join(f"{k}: {v}" for k, v in bus.items()) + "}}\n"
        "  cameras: {gate: {" + ", ".join(f"{k}: {v}" for k, v in cam.items()) + "}}\n"
    )


# --- the schema itself ----------------------------------------------------------------


def test_the_schema_is_a_valid_draft_2020_12_schema() -> None:
    schema = file_schema()
    assert schema["$schema"] == SCHEMA_DIALECT
    jsonschema.Draft202012Validator.check_schema(schema)


def test_the_root_names_the_loaders_sections_and_nothing_else() -> None:
    schema = file_schema()
    assert tuple(schema["properties"]) == SECTIONS == tuple(TourFile.model_fields)
    assert schema["additionalProperties"] is False


def _keywords(node: object, *, inside_properties: bool = False) -> Iterator[str]:
    if isinstance(node, dict):
        for key, value in node.items():
            if not inside_properties:
                yield key
            # The children of properties and $defs are names, not keywords.
            yield from _keywords(value, inside_properties=key in ("properties", "$defs"))
    elif isinstance(node, list):
        for item in node:
            yield from _keywords(item)


# Keywords draft 7 has too: most YAML language servers implement draft 7, and one that
# meets a keyword it does not know ignores that rule without a word.
DRAFT_7_KEYWORDS = {
    "$schema", "$ref", "$defs", "title", "description", "default", "examples",
    "type", "enum", "const", "pattern", "minimum", "maximum", "format",
    "properties", "additionalProperties", "required", "propertyNames", "minProperties",
    "items", "minItems", "uniqueItems", "minLength",
    "anyOf", "oneOf", "allOf", "not", "if", "then", "else",
}  # fmt: skip


def test_the_schema_uses_only_keywords_draft_7_knows() -> None:
    assert set(_keywords(file_schema())) <= DRAFT_7_KEYWORDS


# --- the example site -------------------------------------------------------------------

EXAMPLE_FILES = sorted(EXAMPLE.glob("*.yaml"))


def test_the_example_site_has_files() -> None:
    assert len(EXAMPLE_FILES) >= 5


@pytest.mark.parametrize("path", EXAMPLE_FILES, ids=lambda p: p.name)
def test_every_example_file_matches_the_schema(path: Path) -> None:
    assert schema_errors(path.read_text()) == []


# --- the schema judges as the loader does -------------------------------------------------

# (file text, both accept it, why the row is here)
AGREE = [
    (tour(), True, "the smallest tour"),
    (tour(dwell="1m30s"), True, "units largest first"),
    (tour(dwell="250ms"), True, "milliseconds"),
    (tour(dwell="1.5s"), True, "decimal seconds"),
    (tour(dwell="'10 S'"), True, "spaces and capitals are dropped before parsing"),
    (tour(dwell="0s"), True, "a dwell may be zero"),
    (tour(dwell="10"), False, "a bare number has no unit"),
    (tour(dwell="-5s"), False, "no length counts backwards"),
    (tour(dwell="1.2345s"), False, "millisecond resolution: three decimals at most"),
    (tour(dwell="5sec"), False, "not a unit"),
    (tour(dwell="30s2m"), False, "units largest first"),
    (tour(steps="[{wait: 0s}]"), False, "a wait must be longer than 0s"),
    (tour(steps="[{goto: HOME}]"), True, "preset names in any case"),
    (tour(steps="[{goto: 0}]"), False, "presets start at 1"),
    (tour(steps="[{goto: 33}]"), False, "33 is the TX1500 2# key, not a preset"),
    (tour(steps="[{goto: '3'}]"), False, "a preset is a number, not text"),
    (tour(steps="[{goto: 3, wait: 2s}]"), False, "one step per list item"),
    (tour(steps="[{dwell: 2s}]"), False, "a step needs its verb"),
    (tour(steps="[]"), False, "a tour needs a step"),
    (tour(steps="[{move: 'Left, up', for: 2s}]"), True, "directions as text, commas or spaces"),
    (tour(steps="[{move: [right, out], for: 2s}]"), True, "directions as a list"),
    (tour(steps="[{move: sideways, for: 2s}]"), False, "not a direction"),
    (tour(steps="[{move: left}]"), False, "a move needs for"),
    (tour(steps="[{move: left, speed: 0x3F, for: 2s}]"), True, "0x3F is the top of both axes"),
    (tour(steps="[{move: left, speed: 0x40, for: 2s}]"), False, "tilt tops out at 0x3F"),
    (tour(steps="[{move: left, pan_speed: 0x40, for: 2s}]"), True, "pan goes to 0x40"),
    (tour(steps="[{move: left, pan_speed: '0x20', for: 2s}]"), True, "hex as text"),
    (tour(steps="[{move: left, speed: 9, tilt_speed: 9, for: 2s}]"), False, "speed or per axis"),
    (tour(steps="[{move: in, zoom_speed: 4, for: 2s}]"), False, "zoom lens speed is 0-3"),
    (tour(steps="[{patrol: 3, for: 1m}]"), False, "the receiver has patrols 1 and 2"),
    (tour(steps="[{autopan: 3m}]"), True, "autopan takes a duration"),
    (tour(steps="[{aux: 9, for: 2s}]"), False, "outputs are 1-8"),
    (tour(steps="[{aux: wiper, for: 2s}]"), True, "an output by name"),
    (tour(steps="[{wash: 8s, for: 2s}]"), False, "wash says its own length"),
    (tour(cameras="gate"), True, "one camera without a list"),
    (tour(cameras="[]"), False, "an empty camera list"),
    (tour(cameras="[gate, gate]"), False, "a camera listed twice"),
    (tour(repeat="Once"), True, "repeat words in any case"),
    (tour(repeat="3"), True, "a number of rounds"),
    (tour(repeat="20m"), True, "rounds for a while"),
    (tour(repeat="0"), False, "at least one round"),
    (tour(repeat="0s"), False, "a repeat duration must be longer than 0s"),
    (tour(schedule='{cron: "0 3 * * *"}'), False, "repeat forever (the default) needs a window"),
    (tour(schedule='{cron: "0 3 * * *"}', repeat="forever"), False, "likewise, written"),
    (tour(schedule='{cron: "0 3 * * *"}', repeat="2"), True, "a trigger with rounds"),
    (tour(random="true", direction="backward"), False, "random order has no direction"),
    (tour(random="true", direction="forward"), True, "forward is the default, so allowed"),
    (tour(direction="alternate"), True, "there and back"),
    (tour(direction="Backward"), False, "direction is lower case"),
    (tour(end="Return"), True, "end words in any case"),
    (tour(end="5"), True, "end at a preset"),
    (tour(end="away"), False, "not an end position"),
    (tour(priority="99"), True, "the top priority"),
    (tour(priority="100"), False, "priority is 0-99"),
    (tour(priority="'5'"), False, "a priority is a number, not text"),
    (tour(name="t"), False, "the name is the key above"),
    (tour(dwel="10s"), False, "an unknown key"),
    (tour(seed="7"), True, "a seed"),
    ("tours:\n  'bad name': {cameras: gate, steps: [{goto: 3}]}\n", False, "a name with a space"),
    ("tour:\n  t: {}\n", False, "an unknown section"),
    # schedules
    (tour(schedule="{window: {from: 'Dusk + 15m', to: '02:00:30'}}"), True, "sun event, offset"),
    (tour(schedule="{window: {from: '24:00', to: '06:00'}}"), False, "midnight is 00:00"),
    (tour(schedule="{window: {from: '7:5', to: '06:00'}}"), False, "minutes have two digits"),
    (tour(schedule="{window: {from: dusk+1.5s, to: dawn}}"), True, "offsets: the one grammar"),
    (tour(schedule="{window: {from: noon, to: dawn}}"), False, "not a sun event"),
    (tour(schedule="{window: {from: dusk}}"), False, "a window needs its end"),
    (tour(schedule="{days: mon-fri}"), False, "neither a window nor a trigger"),
    (tour(schedule="{cron: '0 3 * * *', every: 1h}", repeat="1"), False, "two triggers"),
    (tour(schedule="{every: 15m, anchor: '00:05'}", repeat="1"), True, "every from an anchor"),
    (tour(schedule="{every: 15m, anchor: dusk}", repeat="1"), False, "an anchor is a clock time"),
    (tour(schedule="{window: {from: dusk, to: dawn}, anchor: '00:05'}"), False, "no every"),
    (tour(schedule="{every: 1.5s}", repeat="1"), True, "every: the one grammar, decimals too"),
    (tour(schedule="{every: 1500ms}", repeat="1"), True, "every in milliseconds"),
    (tour(schedule="{every: 0s}", repeat="1"), False, "every must be at least 1s"),
    (tour(schedule="{at: dusk}", repeat="1"), True, "one time"),
    (tour(schedule="{at: ['06:30', sunset-5m]}", repeat="1"), True, "a list of times"),
    (tour(schedule="{at: []}", repeat="1"), False, "an empty list of times"),
    (
        tour(schedule="{window: {from: dusk, to: dawn}, days: 'Mon, sat-sun'}"),
        True,
        "weekdays as text: commas, ranges, any case",
    ),
    (
        tour(schedule="{window: {from: dusk, to: dawn}, days: [mon-wed, Sunday]}"),
        True,
        "weekdays as a list, full names",
    ),
    (tour(schedule="{window: {from: dusk, to: dawn}, days: weekdays}"), False, "not a day"),
    (tour(schedule="{window: {from: dusk, to: dawn}, days: []}"), False, "no days at all"),
    (
        tour(schedule="{window: {from: dusk, to: dawn}, except: [2026-12-25]}"),
        True,
        "dates to leave out",
    ),
    (
        tour(schedule="{window: {from: dusk, to: dawn}, except: 2026-12-25}"),
        False,
        "except takes a list even for one date",
    ),
    (
        tour(schedule="{window: {from: dusk, to: dawn}, dates: {from: 2026-04-01}}"),
        True,
        "a date range open at its end",
    ),
    # jobs and relays
    (tour("jobs"), True, "the smallest job"),
    (tour("jobs", type="maintenance"), True, "a job may say its type"),
    (tour("jobs", type="relay"), False, "a relay is written under relays"),
    (tour("jobs", repeat="forever"), False, "forever needs a window"),
    (tour("relays"), True, "the smallest relay"),
    (tour("relays", schedule="{at: dusk}"), False, "a relay on a trigger needs for"),
    (tour("relays", schedule="{at: dusk}", **{"for": "1h"}), True, "on for an hour"),
    (tour("relays", **{"for": "1h"}), False, "a window already says how long"),
    (tour("relays", aux="-"), False, "a relay needs its output"),
    (tour("relays", steps="[{wait: 1s}]"), False, "relays have no steps"),
    # the site
    (site(), True, "the smallest site"),
    (site(address="97"), False, "addresses are 1-96"),
    (site(home="0"), False, "presets start at 1"),
    (site(aux="[lights, wiper]"), True, "the spec's outputs by name"),
    (site(aux="[floodlight]"), False, "a list names only the spec's three"),
    (site(aux="{floodlight: 4}"), True, "a mapping names any output"),
    (site(aux="{floodlight: 9}"), False, "outputs are 1-8"),
    (site(transit="2s"), True, "a camera's own transit"),
    (site(bus_baud="19200"), True, "another line speed"),
    (site(bus_baud="10"), False, "below the slowest baud"),
    (site(bus_format="'8e1'"), True, "parity in any case"),
    (site(bus_format="8E1"), False, "unquoted, YAML reads 8E1 as the number 80"),
    (site(bus_format="8X1"), False, "not a parity"),
    (site(bus_address_gap="80ms"), True, "a gap between frames to one address"),
]


@pytest.mark.parametrize(("text", "valid", "why"), AGREE, ids=[row[2] for row in AGREE])
def test_the_schema_and_the_loader_agree(text: str, valid: bool, why: str) -> None:
    assert loader_accepts(text) is valid, f"the loader: {why}"
    errors = schema_errors(text)
    assert (errors == []) is valid, f"the schema: {why}: {errors}"


# What a schema cannot know; each is the loader's alone. (file text, why)
LOADER_ONLY = [
    (tour(cameras="[nobody]"), "camera names are the site's"),
    (tour(steps="[{goto: wash}]", cameras="[car-park]"), "car-park has no wash preset"),
    (tour(steps="[{lights: 20h}]"), "over the site's relay limit for lights"),
    (tour(steps="[{move: [left, right], for: 2s}]"), "two directions of one axis"),
    (tour(dwell="8d"), "durations are at most 7d"),
    (tour(schedule="{every: 25h}", repeat="1"), "every is at most 24h"),
    (tour(schedule="{window: {from: '18:00', to: '18:00'}}"), "a window of no time"),
    (tour(schedule="{cron: '0 3 * *'}", repeat="1"), "cron needs five fields"),
    (tour(steps="[{move: left, for: 50ms}]"), "shorter than the bus's address_gap"),
]


@pytest.mark.parametrize(("text", "why"), LOADER_ONLY, ids=[row[1] for row in LOADER_ONLY])
def test_the_loader_alone_refuses(text: str, why: str) -> None:
    assert not loader_accepts(text), why
    assert schema_errors(text) == [], why


# Where the schema is stricter than the loader, on purpose. (file text, why)
SCHEMA_STRICTER = [
    (tour(random="yes"), "YAML 1.2 reads yes as text; write true"),
    (tour(seed="'7'"), "a seed written as text"),
]


@pytest.mark.parametrize(("text", "why"), SCHEMA_STRICTER, ids=[row[1] for row in SCHEMA_STRICTER])
def test_the_schema_alone_refuses(text: str, why: str) -> None:
    assert loader_accepts(text), why
    assert schema_errors(text) != [], why


def test_a_refused_value_is_reported_at_its_path() -> None:
    errors = schema_errors(tour(steps="[{goto: 3}, {goto: 40}]"))
    assert errors and all(e.startswith("tours.t.steps.1") for e in errors)


def test_defaults_are_written_as_in_files() -> None:
    defs: dict[str, Any] = file_schema()["$defs"]
    assert defs["Tour"]["properties"]["dwell"]["default"] == "10s"
    assert defs["Tour"]["properties"]["repeat"]["default"] == "forever"
    assert defs["MaintenanceJob"]["properties"]["repeat"]["default"] == 1
    assert defs["MaintenanceJob"]["properties"]["end"]["default"] == "return"
    assert defs["Defaults"]["properties"]["resume_after"]["default"] == "2m"
    assert defs["Bus"]["properties"]["address_gap"]["default"] == "0s"
