"""The presets each camera's routines go to."""

from __future__ import annotations

from pathlib import Path

from scheduler.tour.loader import load_paths
from scheduler.tour.presets import camera_presets

TOURS = Path(__file__).resolve().parents[2] / "tours"


def test_each_camera_gets_the_presets_of_its_tours_jobs_and_alarms_once_in_order() -> None:
    presets = camera_presets(load_paths([TOURS]))
    # gate: the night perimeter 2-6, the day watch 7-9, the PIR alarm 4 (again), and the
    # nightly wash's "goto: wash", its wash preset 20.
    assert presets["gate"] == [2, 3, 4, 5, 6, 7, 8, 9, 20]
    # car-park: the day watch and the PIR alarm's per-camera 6; no wash, no night tour.
    assert presets["car-park"] == [6, 7, 8, 9]
    # workshop: the pontoon sweep's 10, the fuel door alarm's 7, the wash.
    assert presets["workshop"] == [7, 10, 20]


def test_a_preset_a_routine_ends_at_is_one_and_home_is_resolved(tmp_path: Path) -> None:
    (tmp_path / "site.yaml").write_text((TOURS / "site.yaml").read_text())
    (tmp_path / "extra.yaml").write_text(
        "tours:\n"
        "  look:\n"
        "    cameras: [car-park]\n"
        "    schedule: {window: {from: '08:00', to: '09:00'}}\n"
        "    end: 12\n"
        "    steps: [{goto: home}, {goto: 11}]\n"
    )
    presets = camera_presets(load_paths([tmp_path]))
    assert presets["car-park"] == [1, 11, 12], "home is car-park's 1"
    assert presets["gate"] == []
