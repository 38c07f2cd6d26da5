"""``bbv tour validate`` and ``bbv tour preview``, run in-process."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from scheduler.cli import main

ROOT = Path(__file__).resolve().parents[2]

SITE = """\
site:
  name: cli-site
  timezone: Europe/London
  location: {latitude: 51.5, longitude: -0.12}
  buses: {main: {port: "loop://"}}
  cameras:
    gate: {address: 1, home: 1}
"""


@pytest.fixture(autouse=True)
def _at_the_root(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# --- validate ------------------------------------------------------------------


def test_validate_the_example_site(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(capsys, "tour", "validate", "tours/", "--at", "2026-01-05")
    assert (code, out, err) == (
        0,
        "tours/: 1 site, 5 cameras, 3 tours, 4 jobs, 2 alarms: valid\n",
        "",
    )


def test_validate_as_json(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "tour", "validate", "tours/", "--at", "2026-06-21T12:00Z", "--json")
    assert code == 0
    assert json.loads(out) == {
        "paths": ["tours/"],
        "valid": True,
        "sites": 1,
        "cameras": 5,
        "tours": 3,
        "jobs": 4,
        "alarms": 2,
    }


def _bad(tmp_path: Path) -> Path:
    (tmp_path / "site.yaml").write_text(SITE)
    (tmp_path / "tours.yaml").write_text(
        "tours:\n"
        "  walk:\n"
        "    cameras: [gat]\n"
        "    schedule: {window: {from: dusk, to: dawn}}\n"
        "    steps:\n"
        "      - goto: 98\n"
    )
    return tmp_path


def test_validate_prints_every_problem_with_its_place(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    where = _bad(tmp_path)
    code, out, err = run(capsys, "tour", "validate", str(where))
    assert code == 1
    assert out == ""
    assert err.splitlines() == [
        f"{where}/tours.yaml:3:15: tours.walk.cameras[0]: no camera 'gat' on site cli-site; "
        "did you mean 'gate'?",
        f"{where}/tours.yaml:6:15: tours.walk.steps[0].goto: preset 98 is special: use patrol 2 "
        "(go to preset 98)",
        "bbv: error: 2 problems found",
    ]


def test_validate_problems_as_json(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, out, _ = run(capsys, "tour", "validate", str(_bad(tmp_path)), "--json")
    assert code == 1
    document = json.loads(out)
    assert document["valid"] is False
    assert len(document["problems"]) == 2


def test_validate_names_each_mistake_once_with_its_place(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    (tmp_path / "site.yaml").write_text(
        SITE.replace("{address: 1, home: 1}", "{address: 1, home: 1, aux: {floodlight: 4}}")
    )
    (tmp_path / "empty.yaml").write_text("")
    # A copy of another site with a tour on its own camera: the copy is the mistake.
    (tmp_path / "spare.yaml").write_text(
        SITE.replace("cli-site", "old-site").replace("gate:", "tower:")
        + (
            "tours:\n"
            "  tower-watch:\n"
            "    cameras: [tower]\n"
            "    schedule: {window: {from: dusk, to: dawn}}\n"
            "    steps: [{goto: 3}]\n"
        )
    )
    (tmp_path / "tours.yaml").write_text(
        "tours:\n"
        "  walk:\n"
        "    cameras: [gate]\n"
        '    schedule: {window: {from: "18:00", to: "18:00"}}\n'
        "    dwell: -12s\n"
        "    steps: [{goto: 3}]\n"
        "relays:\n"
        "  flood:\n"
        "    cameras: [gate]\n"
        "    aux: floodlite\n"
        "    schedule: {window: {from: dusk, to: dawn}}\n"
    )
    code, out, err = run(capsys, "tour", "validate", str(tmp_path))
    assert (code, out) == (1, "")
    assert err.splitlines() == [
        f"{tmp_path}/empty.yaml:1:1: the file is empty; expected top-level site:, tours:, "
        "jobs:, relays: or alarms:",
        f"{tmp_path}/spare.yaml:1:1: a second site: (the first is at {tmp_path}/site.yaml:1); "
        "give one site only",
        f"{tmp_path}/tours.yaml:4:44: tours.walk.schedule.window.to: from and to are both "
        "18:00: a window must end after it starts; for a whole day write "
        "window: {from: '00:00', to: '00:00'}",
        f"{tmp_path}/tours.yaml:5:12: tours.walk.dwell: duration '-12s' must not be negative",
        f"{tmp_path}/tours.yaml:10:10: relays.flood.aux: camera gate has no 'floodlite' output; "
        "it has floodlight 4; did you mean 'floodlight'?",
        "bbv: error: 5 problems found",
    ]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["tour", "validate", "tours/", "--at", "yesterday"],
            "bbv: error: --at 'yesterday': give now, a date (2026-12-24), a local time "
            "(2026-12-24T22:00) or an instant (2026-12-24T22:00Z)\n",
        ),
        (
            ["tour", "validate", "tours/", "--horizon", "soon"],
            "bbv: error: --horizon 'soon' is not a duration; write a duration with units, "
            "such as 500ms, 10s, 2m, 1h30m or 1d\n",
        ),
        (
            ["tour", "preview", "tours/", "--for", "40d"],
            "bbv: error: --for '40d' is longer than 31d\n",
        ),
        (
            ["tour", "preview", "tours/", "--from", "2026-01-06", "--camera", "9"],
            "bbv: error: --camera '9': no such camera; the site has gate (1), quay (2), "
            "pontoon (3), car-park (4), workshop (5)\n",
        ),
    ],
)
def test_bad_arguments_are_one_line(
    capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    code, out, err = run(capsys, *argv)
    assert (code, out, err) == (1, "", message)


def test_no_such_path(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(capsys, "tour", "validate", "no/such/dir")
    assert code == 1
    assert err.splitlines() == [
        "no/such/dir: no such file or directory",
        "bbv: error: 1 problem found",
    ]


# --- preview -------------------------------------------------------------------


def test_preview_the_nightly_wash_on_the_gate(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(
        capsys,
        "tour",
        "preview",
        "tours/",
        "--from",
        "2026-01-06T03:19:58",
        "--for",
        "1m",
        "--camera",
        "gate",
        "--list",
    )
    assert (code, err) == (0, "")
    wash = [line for line in out.splitlines() if "nightly-wash" in line]
    # gate: 2 s transit and 2 s at the wash preset, 8 s of wash, 6 s of wiper; the
    # return goto is dropped because the night tour takes the camera back.
    assert [" ".join(line.split()) for line in wash] == [
        "2026-01-06 03:20:00.000 GMT gate #1 goto 20 nightly-wash step 1: goto wash",
        "2026-01-06 03:20:04.000 GMT gate #1 aux wash on nightly-wash step 2: wash on for 8s",
        "2026-01-06 03:20:12.000 GMT gate #1 aux wash off nightly-wash step 2: wash on for 8s",
        # The wiper's ON waits out the site's 80 ms address gap after the wash's OFF.
        "2026-01-06 03:20:12.080 GMT gate #1 aux wiper on nightly-wash step 3: wiper on for 6s",
        "2026-01-06 03:20:18.000 GMT gate #1 aux wiper off nightly-wash step 3: wiper on for 6s",
    ]
    assert all(" gate " in line for line in out.splitlines() if line.startswith("2026"))
    assert any(line.startswith("held back: ") for line in out.splitlines())
    summary = out.splitlines()[-1]
    assert summary.startswith("bus main: ")
    assert summary.endswith("of 120 frames/s)")


def test_preview_json_lines(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(
        capsys,
        "tour",
        "preview",
        "tours/",
        "--from",
        "2026-01-06T03:20:00Z",
        "--for",
        "20s",
        "--camera",
        "1",
        "--list",
        "--json",
    )
    assert code == 0
    records = [json.loads(line) for line in out.splitlines()]
    commands = [r for r in records if r["type"] == "command"]
    assert commands[0] == {
        "type": "command",
        "time": "2026-01-06T03:20:00.000+00:00",
        "utc": "2026-01-06T03:20:00.000+00:00",
        "camera": "gate",
        "address": 1,
        "bus": "main",
        "command": "goto 20",
        "lane": "scheduled",
        "source": "nightly-wash",
        "kind": "job",
        "step": 1,
        "round": 1,
        "label": "goto wash",
    }
    assert {c["lane"] for c in commands if c["command"].endswith("off")} == {"safety"}
    (bus,) = [r for r in records if r["type"] == "bus"]
    assert bus["bus"] == "main"
    assert bus["capacity_fps"] == 120
    assert bus["over"] is False


def test_preview_json_says_how_many_commands_were_held_back(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    (tmp_path / "site.yaml").write_text(
        SITE.replace("gate: {address: 1, home: 1}", "gate: {address: 1, home: 1, wash_preset: 9}")
    )
    (tmp_path / "walk.yaml").write_text(
        "tours:\n  walk:\n    cameras: [gate]\n"
        '    schedule: {window: {from: "22:00", to: "06:00"}}\n    steps: [{goto: 3}]\n'
        "jobs:\n  wash:\n    cameras: [gate]\n"
        '    schedule: {cron: "0 23 * * *"}\n    steps: [{goto: wash}, {wash: 5s}]\n'
    )
    code, out, _ = run(
        capsys,
        "tour",
        "preview",
        str(tmp_path),
        "--from",
        "2026-01-05T22:59:50Z",
        "--for",
        "40s",
        "--list",
        "--json",
    )
    assert code == 0
    records = [json.loads(line) for line in out.splitlines()]
    # The walk's gotos come every 13 s from 22:00 (3 s transit, 10 s dwell): 22:59:48 is
    # before the range; 23:00:01 and 23:00:14 fall in the wash (23:00:00-23:00:18), and
    # so does the wash's way back as the walk takes the camera again.
    assert records[-1] == {"type": "held", "commands": 3}
    sent = [
        (r["time"][11:19], r["source"], r["command"]) for r in records if r["type"] == "command"
    ]
    assert sent == [
        ("23:00:00", "wash", "goto 9"),
        ("23:00:13", "wash", "aux wash on"),
        ("23:00:18", "wash", "aux wash off"),
        ("23:00:27", "walk", "goto 3"),
    ]


def test_preview_across_the_autumn_repeat_hour(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(
        capsys,
        "tour",
        "preview",
        "tours/",
        "--from",
        "2026-10-25T00:30+01:00",
        "--for",
        "2h",
        "--camera",
        "quay",
        "--list",
    )
    assert code == 0
    one_oclock = [line.split()[2] for line in out.splitlines() if line[11:13] == "01"]
    assert set(one_oclock) == {"BST", "GMT"}  # 01:xx happens twice; the zone tells them apart


def test_preview_in_utc_and_today_without_a_date(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    (tmp_path / "site.yaml").write_text(SITE)
    summer = ("tour", "preview", str(tmp_path), "--from", "2026-07-06T12:00", "--for", "1h")
    code, out, _ = run(capsys, *summer, "--utc")
    assert code == 0
    assert out.splitlines()[0] == (
        "nothing runs from 2026-07-06 11:00:00.000 UTC to 2026-07-06 12:00:00.000 UTC"
    ), "noon BST is 11:00 UTC"
    code, out, _ = run(capsys, "tour", "preview", str(tmp_path), "--from", "now", "--for", "1m")
    assert code == 0
    assert re.match(r"nothing runs from \d\d:\d\d:\d\d\.\d{3} (GMT|BST) to ", out), (
        "today's time carries no date"
    )


def test_preview_when_nothing_runs(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    (tmp_path / "site.yaml").write_text(SITE)
    code, out, _ = run(
        capsys,
        "tour",
        "preview",
        str(tmp_path),
        "--from",
        "2026-01-06T12:00",
        "--for",
        "1h",
        "--list",
    )
    assert code == 0
    assert out.splitlines()[0] == (
        "nothing runs from 2026-01-06 12:00:00.000 GMT to 2026-01-06 13:00:00.000 GMT"
    )
    assert out.splitlines()[-1].startswith(
        "bus main: 0 frames, mean 0.000 frames/s, peak 0 frames/s"
    )


def test_preview_writes_a_picture(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    picture = tmp_path / "day.svg"
    code, _, _ = run(
        capsys,
        "tour",
        "preview",
        "tours/",
        "--from",
        "2026-01-06",
        "--for",
        "1d",
        "--svg",
        str(picture),
    )
    assert code == 0
    assert picture.read_text().startswith("<svg ")
    nowhere = tmp_path / "no" / "dir.svg"
    code, _, err = run(
        capsys, "tour", "preview", "tours/", "--from", "2026-01-06", "--svg", str(nowhere)
    )
    assert code == 1
    assert err == f"bbv: error: --svg {nowhere}: cannot write: no such file or directory\n"


def test_help_teaches_with_examples(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "tour", "preview", "--help")
    assert code == 0
    assert "bbv tour preview tours/ --from 2026-01-05T16:00 --for 30m" in out
    code, out, _ = run(capsys, "tour", "validate", "--help")
    assert "file:line:column" in out


def test_a_preview_is_a_summary_unless_listed(capsys: pytest.CaptureFixture[str]) -> None:
    day = ("tour", "preview", "tours/", "--from", "2026-01-06", "--for", "1d")
    code, listed, _ = run(capsys, *day, "--list")
    assert code == 0
    commands = [line for line in listed.splitlines() if line.startswith("2026-")]
    code, out, _ = run(capsys, *day)
    assert code == 0
    lines = out.splitlines()
    assert lines[0] == "harbour-yard: 2026-01-06 00:00:00.000 GMT to 2026-01-07 00:00:00.000 GMT"
    assert lines[1].startswith(f"{len(commands):,} commands, ")
    assert lines[1].endswith(" held back (--list prints each one)")
    sent = [re.search(r" ([\d,]+) sent", line) for line in lines]
    # Per camera and tour or job, what the listing sends.
    assert sum(int(m[1].replace(",", "")) for m in sent if m) == len(commands)
    assert "summary" in run(capsys, "tour", "preview", "--help")[1]
    code, again, _ = run(capsys, *day, "--summary")
    assert (code, again) == (0, out)


def test_a_summary_as_json_agrees_with_the_json_listing(
    capsys: pytest.CaptureFixture[str],
) -> None:
    day = ("tour", "preview", "tours/", "--from", "2026-01-06", "--for", "1d", "--json")
    for camera in ([], ["--camera", "gate"]):
        code, listed, _ = run(capsys, *day, *camera, "--list")
        assert code == 0
        records = [json.loads(line) for line in listed.splitlines()]
        counted: dict[tuple[str, str], int] = {}
        for record in records:
            if record["type"] == "command":
                key = (record["camera"], record["source"])
                counted[key] = counted.get(key, 0) + 1
        code, out, _ = run(capsys, *day, *camera)
        assert code == 0
        (summary,) = [json.loads(line) for line in out.splitlines()]
        found = {
            (c["camera"], r["source"]): r["commands"] for c in summary["cameras"] for r in c["runs"]
        }
        assert {k: n for k, n in found.items() if n} == counted
        assert summary["held"] == records[-1]["commands"]  # the held-back count
        buses = [r for r in records if r["type"] == "bus"]
        assert [b["frames"] for b in summary["buses"]] == [b["frames"] for b in buses]
        assert [b["peak_fps"] for b in summary["buses"]] == [b["peak_fps"] for b in buses]


def test_list_and_summary_are_one_or_the_other(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(capsys, "tour", "preview", "tours/", "--list", "--summary")
    assert code == 2
    assert "not allowed with argument" in err
