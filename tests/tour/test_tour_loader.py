"""Files and directories in, a bundle (or every problem) out; stored documents and YAML back."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path

import pytest
from tourkit import NIGHT, NOW, SITE, load, problems, tours_text, without_place

from scheduler.errors import ValidationError
from scheduler.tour.loader import bundle_from_documents, load_paths, load_texts, to_yaml
from scheduler.tour.model import Definition, MaintenanceJob, RelayJob, Tour

TOURS = Path(__file__).resolve().parents[2] / "tours"


# --- the example site -----------------------------------------------------------


@pytest.mark.parametrize(
    "now",
    [
        datetime(2026, 1, 5, 12, tzinfo=UTC),  # winter: long nights
        datetime(2026, 6, 21, 12, tzinfo=UTC),  # midsummer: dusk after 21:00
        datetime(2026, 3, 28, 12, tzinfo=UTC),  # the night the clocks go forward
        datetime(2026, 10, 24, 12, tzinfo=UTC),  # the night they go back
    ],
    ids=["winter", "midsummer", "spring-forward", "autumn-back"],
)
def test_the_example_site_is_valid_all_year(now: datetime) -> None:
    bundle = load_paths([TOURS], now=now)
    assert list(bundle.site.cameras) == ["gate", "quay", "pontoon", "car-park", "workshop"]
    assert sorted(bundle.tours) == ["day-watch", "night-perimeter", "pontoon-sweep"]
    assert sorted(bundle.jobs) == ["nightly-wash", "wiper-sweep", "workshop-flood", "yard-lights"]
    assert isinstance(bundle.jobs["yard-lights"], RelayJob)
    assert isinstance(bundle.jobs["nightly-wash"], MaintenanceJob)
    assert sorted(bundle.alarms) == ["fuel-door", "gate-pir"]


def test_the_example_site_uses_the_specs_aux_numbers_and_a_rename() -> None:
    site = load_paths([TOURS]).site
    assert site.cameras["gate"].aux == {"lights": 1, "wiper": 2, "wash": 3}
    assert site.cameras["car-park"].aux == {"lights": 1, "wiper": 2}
    assert site.cameras["workshop"].aux == {"wiper": 2, "wash": 3, "floodlight": 4}
    assert site.buses["main"].capacity_fps == pytest.approx(120.0)


def test_files_and_directories_each_file_once(tmp_path: Path) -> None:
    (tmp_path / "site.yaml").write_text(SITE)
    (tmp_path / "more").mkdir()
    (tmp_path / "more" / "night.yml").write_text(
        tours_text({"night": {"cameras": ["gate"], "schedule": NIGHT, "steps": [{"goto": 3}]}})
    )
    (tmp_path / "more" / "notes.txt").write_text("not yaml, not read")
    bundle = load_paths([tmp_path, tmp_path / "site.yaml"])
    assert list(bundle.tours) == ["night"]
    origin = bundle.origins[("tours", "night")]
    assert origin.file == str(tmp_path / "more" / "night.yml")


# --- problems with files as a whole -------------------------------------------


def test_paths_that_are_not_there(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValidationError) as caught:
        load_paths([tmp_path / "nope.yaml", tmp_path / "empty"])
    assert caught.value.problems == [
        f"{tmp_path / 'empty'}: no .yaml or .yml files in this directory",
        f"{tmp_path / 'nope.yaml'}: no such file or directory",
    ]


def test_a_file_that_is_not_text(tmp_path: Path) -> None:
    (tmp_path / "site.yaml").write_text(SITE)
    (tmp_path / "bin.yaml").write_bytes(b"tours: \xff\xfe\n")
    with pytest.raises(ValidationError) as caught:
        load_paths([tmp_path])
    assert caught.value.problems == [
        f"{tmp_path / 'bin.yaml'}:1:8: not UTF-8 text (byte 0xff); save the file as UTF-8"
    ]


def test_a_byte_that_is_not_utf8_is_placed_by_line_and_character(tmp_path: Path) -> None:
    (tmp_path / "site.yaml").write_text(SITE)
    # Line 3; "café" before it is four characters, five bytes.
    (tmp_path / "t.yaml").write_bytes("tours:\n  x:\n    description: café".encode() + b"\x80\n")
    with pytest.raises(ValidationError) as caught:
        load_paths([tmp_path])
    assert caught.value.problems == [
        f"{tmp_path / 't.yaml'}:3:22: not UTF-8 text (byte 0x80); save the file as UTF-8"
    ]


def _alias_bomb(levels: int, width: int = 9) -> str:
    lines = [f"a0: &a0 [{', '.join(['x'] * width)}]"]
    for level in range(1, levels + 1):
        lines.append(f"a{level}: &a{level} [{', '.join([f'*a{level - 1}'] * width)}]")
    return "\n".join(lines) + "\n"


def test_aliases_that_expand_to_millions_of_values_are_refused_at_once() -> None:
    # 9 ** 9 leaves: minutes and gigabytes if expanded.
    with pytest.raises(ValidationError) as caught:
        load_texts({"site.yaml": SITE, "bomb.yaml": _alias_bomb(8)})
    assert caught.value.problems == [
        # a0 is 1 + 9 values, each level 1 + 9 of the one below: 435,848,050 for a8; with
        # the top mapping (1, 9 keys) and every level, 490,329,064. The mark is the value
        # aliased most (a7's, 9 times over).
        "bomb.yaml:8:5: not valid YAML: aliases expand to 490,329,064 values, more than "
        "1,000,000 beyond those written out; write the repeated parts out or use fewer aliases"
    ]


WALK = (
    "tours:\n"
    "  one: &walk\n"
    "    cameras: [gate]\n"
    '    schedule: {window: {from: "22:00", to: "23:00"}}\n'
    "    steps: [{goto: 1}, {goto: 2}]\n"
    "  two:\n"
    "    <<: *walk\n"
    "    cameras: [yard]\n"
)


def test_a_merge_key_brings_in_the_anchored_definition() -> None:
    bundle = load_texts({"site.yaml": SITE, "t.yaml": WALK})
    assert bundle.tours["two"].steps == bundle.tours["one"].steps
    assert bundle.tours["two"].cameras == ("yard",)


def test_a_problem_in_a_merged_value_points_where_it_is_written() -> None:
    text = WALK.replace("{goto: 2}", "{goto: 99}") + "    dwell: 3\n"
    with pytest.raises(ValidationError) as caught:
        load_texts({"site.yaml": SITE, "t.yaml": text})
    assert caught.value.problems == [
        "t.yaml:5:31: tours.one.steps[1].goto: preset 99 is special: use autopan (go to "
        "preset 99) / report-position (save preset 99)",
        "t.yaml:5:31: tours.two.steps[1].goto: preset 99 is special: use autopan (go to "
        "preset 99) / report-position (save preset 99)",
        "t.yaml:9:12: tours.two.dwell: duration 3 has no unit; write 3s, or write a duration "
        "with units, such as 500ms, 10s, 2m, 1h30m or 1d",
    ]


@pytest.mark.parametrize(
    ("value", "why"),
    [
        ("2026-02-30", "day is out of range for month"),
        ("2026-13-01", "month must be in 1..12"),
        ("2026-01-01T25:00:00", "hour must be in 0..23"),
    ],
    ids=["30 February", "month 13", "hour 25"],
)
def test_a_date_that_is_not_in_the_calendar_is_placed(value: str, why: str) -> None:
    # YAML reads these as dates while parsing; the parser itself gives no place.
    text = (
        "tours:\n"
        "  night:\n"
        "    cameras: [gate]\n"
        f'    schedule: {{window: {{from: "22:00", to: "06:00"}}, except: [2026-01-01, {value}]}}\n'
        "    steps: [{goto: 1}]\n"
    )
    with pytest.raises(ValidationError) as caught:
        load_texts({"site.yaml": SITE, "t.yaml": text})
    assert caught.value.problems == [
        # Column 75: after '    schedule: {window: {from: "22:00", to: "06:00"}, except:
        # [2026-01-01, '.
        f"t.yaml:4:75: not valid YAML: {value!r} is not a date or time: {why}"
    ]


def test_nesting_deeper_than_the_stack_is_one_line() -> None:
    text = "tours: " + "[" * 5000 + "]" * 5000 + "\n"
    with pytest.raises(ValidationError) as caught:
        load_texts({"site.yaml": SITE, "deep.yaml": text})
    assert caught.value.problems == ["deep.yaml: not valid YAML: nested too deeply to read"]


@pytest.mark.parametrize(
    ("text", "expected", "why"),
    [
        (
            "",
            "t.yaml:1:1: the file is empty; expected top-level site:, tours:, jobs:, relays: "
            "or alarms:",
            "empty",
        ),
        (
            "\n  \n",
            "t.yaml:1:1: the file is empty; expected top-level site:, tours:, jobs:, relays: "
            "or alarms:",
            "blank lines are empty too",
        ),
        (
            "# only a comment\n",
            "t.yaml:1:1: the file holds only comments; expected top-level site:, tours:, jobs:, "
            "relays: or alarms:",
            "comment only",
        ),
        (
            "# a comment\n~\n",
            "t.yaml:2:1: the file's document is empty (null); expected top-level site:, tours:, "
            "jobs:, relays: or alarms:",
            "a null document is placed where it is written",
        ),
        (
            "- a\n- b\n",
            "t.yaml:1:1: expected a mapping with site:, tours:, jobs:, relays: or alarms: "
            "at the top",
            "a list",
        ),
        (
            "tours: 3\n",
            "t.yaml:1:8: tours: must map each tour name to its definition "
            "(night-perimeter: {...}), not 3",
            "a number",
        ),
        (
            "relay: {}\n",
            "t.yaml:1:1: unknown top-level key 'relay'; did you mean 'relays'?",
            "typo",
        ),
        (
            "stuff: {}\n",
            "t.yaml:1:1: unknown top-level key 'stuff'; expected site, tours, jobs, relays, alarms",
            "no near name",
        ),
        (
            "tours:\n  a: {x: 1}\n  a: {x: 2}\n",
            "t.yaml:3:3: not valid YAML: duplicate key 'a': each key may appear once in a mapping",
            "duplicate keys",
        ),
    ],
    ids=lambda v: v if isinstance(v, str) and len(v) < 20 else None,
)
def test_file_shapes(text: str, expected: str, why: str) -> None:
    found = problems({"t.yaml": text})
    assert expected in found, f"{why}: {found}"


def test_no_site_anywhere() -> None:
    with pytest.raises(ValidationError) as caught:
        load_texts({"t.yaml": "tours: {}\n"})
    assert caught.value.problems == [
        "t.yaml: no site found; one file needs a top-level site: (see tours/site.yaml)"
    ]


def test_a_name_is_used_once_across_tours_jobs_and_relays() -> None:
    tour = {"cameras": ["gate"], "schedule": NIGHT, "steps": [{"goto": 3}]}
    relay = {"cameras": ["gate"], "aux": "lights", "schedule": NIGHT}
    found = problems(
        {"a.yaml": tours_text({"same": tour}), "b.yaml": tours_text({"same": relay}, "relays")}
    )
    # (JSON text: the name is on line 3 of each file.)
    assert found == ["b.yaml:3:5: name 'same' is taken by tour same at a.yaml:3"]


def test_a_second_site_is_one_problem_not_one_per_camera_it_brings() -> None:
    # A copy of another site's file dropped in beside this one: its tours name cameras
    # only the refused site has. The duplicate is the one mistake; a name that neither
    # site has is a mistake of its own and is still reported.
    other = SITE.replace("name: test-site", "name: other").replace("gate:", "tower:")
    tours = {
        "watch": {"cameras": ["tower", "yard"], "schedule": NIGHT, "steps": [{"goto": 3}]},
        "typo": {"cameras": ["towr"], "schedule": NIGHT, "steps": [{"goto": 3}]},
    }
    found = problems({"other/site.yaml": other, "other/tours.yaml": tours_text(tours)})
    assert found == [
        "other/site.yaml:1:1: a second site: (the first is at site.yaml:1); give one site only",
        "other/tours.yaml:22:9: tours.typo.cameras[0]: no camera 'towr' on site test-site; "
        "the site has gate, yard, dock",
    ]


def test_the_name_comes_from_the_key() -> None:
    body = {"name": "other", "cameras": ["gate"], "schedule": NIGHT, "steps": [{"goto": 3}]}
    found = [without_place(p) for p in problems({"t.yaml": tours_text({"t": body})})]
    assert found == ["tours.t.name: the name is the key above ('t'); drop name:"]


def test_a_bad_key_name() -> None:
    body = {"cameras": ["gate"], "schedule": NIGHT, "steps": [{"goto": 3}]}
    found = problems({"t.yaml": tours_text({"night walk": body})})
    assert found == [
        "t.yaml:3:5: tours.night walk: name 'night walk' must be 1-64 letters, digits, '-', '_' "
        "or '.', starting with a letter or digit"
    ]


def test_calendar_checks_run_only_when_files_are_otherwise_valid() -> None:
    # The overlap below would be an error from NOW, but the schema error comes alone:
    # no calendar is consulted for files that do not load.
    evening = {
        "cameras": ["gate"],
        "schedule": {"window": {"from": "18:00", "to": "23:00"}},
        "steps": [{"goto": 3}],
    }
    night = {"cameras": ["gate"], "schedule": NIGHT, "steps": [{"goto": 40}]}
    found = [
        without_place(p)
        for p in problems({"t.yaml": tours_text({"e": evening, "n": night})}, now=NOW)
    ]
    assert found == ["tours.n.steps[0].goto: preset must be 1-32, got 40"]


# --- stored documents -------------------------------------------------------------


def test_definitions_of_the_example_site() -> None:
    definitions = load_paths([TOURS]).definitions()
    kinds = [(d.kind, d.name) for d in definitions]
    assert kinds[0] == ("site", "harbour-yard")
    assert ("tour", "night-perimeter") in kinds
    assert ("relay", "yard-lights") in kinds, "a relay schedule is stored as a relay"
    assert ("job", "nightly-wash") in kinds
    wash = next(d for d in definitions if d.name == "nightly-wash")
    assert wash.cameras == ["gate", "quay", "pontoon", "workshop"]
    assert wash.schedule == "cron '20 3 * * *'"
    assert wash.enabled is True
    sweep = next(d for d in definitions if d.name == "wiper-sweep")
    assert sweep.cameras == ["gate", "quay", "pontoon", "car-park", "workshop"]  # cameras: all
    # Documents are plain JSON and use the keys people write.
    night = next(d for d in definitions if d.name == "night-perimeter")
    text = json.dumps(night.document)
    assert '"from": "dusk"' in text
    assert night.document["steps"][3] == {
        "move": "left",
        "speed": 24,
        "pan_speed": None,
        "tilt_speed": None,
        "zoom_speed": None,
        "for": "4s",
    }


def test_documents_give_back_the_same_bundle() -> None:
    bundle = load_paths([TOURS])
    again = bundle_from_documents((d.kind, d.document) for d in bundle.definitions())
    assert again.site == bundle.site
    assert dict(again.tours) == dict(bundle.tours)
    assert dict(again.jobs) == dict(bundle.jobs)
    assert again.origins == {}
    # Definition objects are accepted as they are.
    assert bundle_from_documents(bundle.definitions()).site == bundle.site


def test_bad_documents_name_the_definition_and_field() -> None:
    site = load_paths([TOURS]).definitions()[0]
    tour = {"name": "t", "cameras": ["gaet"], "schedule": NIGHT, "steps": [{"goto": 99}]}
    with pytest.raises(ValidationError) as caught:
        bundle_from_documents([site, ("tour", tour), ("job", {"name": "j", "type": "weird"})])
    assert caught.value.problems == [
        "tours.t.steps[0].goto: preset 99 is special: use autopan (go to preset 99) / "
        "report-position (save preset 99)",
        "jobs.j: type must be 'maintenance', 'relay'",
    ]


def test_documents_need_exactly_one_site() -> None:
    with pytest.raises(ValidationError) as caught:
        bundle_from_documents([])
    assert caught.value.problems == ["site: expected one site document, got 0"]


def test_documents_run_the_same_cross_checks() -> None:
    site = load_paths([TOURS]).definitions()[0]
    tour = {"name": "t", "cameras": ["gaet"], "schedule": NIGHT, "steps": [{"goto": 3}]}
    with pytest.raises(ValidationError) as caught:
        bundle_from_documents([site, ("tour", tour)])
    assert caught.value.problems == [
        "tours.t.cameras[0]: no camera 'gaet' on site harbour-yard; did you mean 'gate'?"
    ]


# --- YAML back out ----------------------------------------------------------------


def test_to_yaml_round_trips_the_example_site() -> None:
    bundle = load_paths([TOURS])
    text = to_yaml(bundle)
    again = load_texts({"export.yaml": text})
    assert again.site == bundle.site
    assert dict(again.tours) == dict(bundle.tours)
    assert dict(again.jobs) == dict(bundle.jobs)
    # From definitions it is the same text, and exporting again changes nothing.
    assert to_yaml(bundle.definitions()) == text
    assert to_yaml(again) == text


def test_to_yaml_is_short_and_reads_like_the_files() -> None:
    text = to_yaml(load_paths([TOURS]))
    assert "    speed: 0x18\n" in text  # speeds in hex, as written
    assert 'schedule: {cron: "20 3 * * *"}' in text
    assert "      - goto: wash\n        dwell: 2s\n" in text  # the verb first
    assert "bus: main" not in text  # the only bus is implied
    assert "pan_speed: null" not in text  # defaults left out
    assert "relays:\n  yard-lights:\n" in text


def test_to_yaml_of_documents_that_do_not_validate() -> None:
    broken = Definition("tour", "t", {"name": "t"}, [], "")
    with pytest.raises(ValidationError):
        to_yaml([broken])


def test_a_tour_for_all_cameras_stays_all() -> None:
    body = {"cameras": "all", "schedule": NIGHT, "steps": [{"goto": 3}], "end": "stay"}
    bundle = load({"t.yaml": tours_text({"t": body})})
    tour = bundle.tours["t"]
    assert isinstance(tour, Tour)
    assert tour.cameras == "all"
    assert bundle.cameras_of(tour) == ["gate", "yard", "dock"]
    assert "cameras: all" in to_yaml(bundle)


def test_values_in_messages_are_written_as_in_yaml() -> None:
    text = (
        "tours:\n"
        "  night:\n"
        "    cameras: [gate]\n"
        '    schedule: {window: {from: "22:00", to: "06:00"}, dates: [2026-01-01, 2026-01-02]}\n'
        "    random: null\n"
        "    steps: [{goto: 1}]\n"
    )
    assert [without_place(p) for p in problems({"t.yaml": text})] == [
        "tours.night.schedule.dates: must be a mapping (key: value), got [2026-01-01, 2026-01-02]",
        "tours.night.random: must be true or false, got null",
    ]
