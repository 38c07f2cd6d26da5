"""The example site in tours/ through the store, with the tour loader's own checks."""

from __future__ import annotations

from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import pytest

from scheduler.errors import ValidationError
from scheduler.store import Database, TourRepository
from scheduler.testing import FakeClock
from scheduler.tour.loader import load_paths, load_texts
from scheduler.tour.model import Definition

TOURS = Path(__file__).resolve().parents[2] / "tours"
ME = "ops@host"
# A winter evening: dusk is before 17:00 in Southampton, so night tours are due soon.
NOW = datetime(2026, 1, 14, 15, 0, tzinfo=UTC)


@pytest.fixture
def repo(db: Database) -> TourRepository:
    return TourRepository(db, clock=FakeClock(NOW))


@pytest.fixture(scope="module")
def example() -> list[Definition]:
    assert any(TOURS.glob("*.yaml")), "tours/ holds no example files"
    return load_paths([TOURS], now=NOW).definitions()


def _by_name(definitions: list[Definition], name: str) -> Definition:
    return next(d for d in definitions if d.name == name)


def _first_tour(definitions: list[Definition]) -> Definition:
    return next(d for d in definitions if d.kind == "tour")


def test_the_examples_apply_then_export_and_apply_back_unchanged(
    repo: TourRepository, example: list[Definition]
) -> None:
    created = repo.apply(example, changed_by=ME, calendar_checked=True)
    assert len(created.created) == len(example)
    exported = repo.export()
    again = load_texts({"export.yaml": exported}, now=NOW).definitions()
    report = repo.apply(again, changed_by=ME)
    assert report.writes == 0
    assert len(report.unchanged) == len(example)


def test_one_exported_tour_carries_its_site_and_applies_back_unchanged(
    repo: TourRepository, example: list[Definition]
) -> None:
    repo.apply(example, changed_by=ME)
    name = _first_tour(example).name
    again = load_texts({"one.yaml": repo.export(name)}).definitions()
    assert sorted(d.kind for d in again) == ["site", "tour"]
    report = repo.apply(again, changed_by=ME)
    assert (report.writes, len(report.unchanged)) == (0, 2)


def test_stored_definitions_keep_their_schedule_line_and_cameras(
    repo: TourRepository, example: list[Definition]
) -> None:
    repo.apply(example, changed_by=ME)
    for definition in example:
        stored = repo.show(definition.name, kind=definition.kind)
        assert (stored.cameras, stored.schedule) == (definition.cameras, definition.schedule)


def test_enabled_tours_and_jobs_have_a_next_run(
    repo: TourRepository, example: list[Definition]
) -> None:
    repo.apply(example, changed_by=ME)
    tour = _first_tour(example).name
    repo.set_enabled(tour, False, changed_by=ME)
    listed = {d.name: d for d in repo.definitions(with_next_run=True)}
    assert listed[tour].next_run is None, "a disabled tour does not run"
    others = [d for d in listed.values() if d.kind not in ("site", "alarm") and d.enabled]
    assert others and all(d.next_run is not None for d in others)
    assert all(d.next_run is None for d in listed.values() if d.kind == "alarm"), "on events"
    site = next(d for d in listed.values() if d.kind == "site")
    assert site.next_run is None


def test_a_definition_that_does_not_fit_the_rest_changes_nothing(
    repo: TourRepository, example: list[Definition]
) -> None:
    repo.apply(example, changed_by=ME)
    first, second = [d for d in example if d.kind == "tour"][:2]
    broken = replace(first, document={**first.document, "cameras": ["no-such-camera"]})
    fine = replace(second, document={**second.document, "priority": 7})
    with pytest.raises(ValidationError) as caught:
        repo.apply([fine, broken], changed_by=ME)
    assert any("no-such-camera" in problem for problem in caught.value.problems)
    assert all(d.revision == 1 for d in repo.definitions())


def test_a_tour_applied_alone_is_checked_against_the_stored_site(
    repo: TourRepository, example: list[Definition]
) -> None:
    site = next(d for d in example if d.kind == "site")
    tour = _first_tour(example)
    repo.apply([site], changed_by=ME)
    assert _names(repo.apply([tour], changed_by=ME).created) == [tour.name]
    # The site alone may not drop a camera the stored tour drives.
    spare = {n: c for n, c in site.document["cameras"].items() if n not in tour.cameras}
    assert spare, "the example site has a camera the first tour does not use"
    with pytest.raises(ValidationError):
        repo.apply([replace(site, document={**site.document, "cameras": spare})], changed_by=ME)
    assert repo.show(site.name).revision == 1


def test_deleting_the_site_that_tours_need_is_refused(
    repo: TourRepository, example: list[Definition]
) -> None:
    repo.apply(example, changed_by=ME)
    site = next(d for d in example if d.kind == "site")
    with pytest.raises(
        ValidationError, match=f"site {site.name} cannot be deleted while 9 definitions"
    ):
        repo.delete(site.name, changed_by=ME)
    assert repo.show(site.name).revision == 1


def test_a_rollback_that_no_longer_fits_the_site_is_refused(
    repo: TourRepository, example: list[Definition]
) -> None:
    site = next(d for d in example if d.kind == "site")
    tour = _first_tour(example)
    repo.apply([site, tour], changed_by=ME)
    # Revision 2 of the tour stops using one camera; then the site loses that camera.
    assert len(tour.cameras) > 1, "the first example tour drives several cameras"
    dropped = tour.cameras[-1]
    narrowed = replace(tour, document={**tour.document, "cameras": tour.cameras[:-1]})
    repo.apply([site, narrowed], changed_by=ME)
    cameras = {n: c for n, c in site.document["cameras"].items() if n != dropped}
    repo.apply(
        [replace(site, document={**site.document, "cameras": cameras}), narrowed], changed_by=ME
    )
    with pytest.raises(ValidationError):
        repo.rollback(tour.name, 1, changed_by=ME)
    assert repo.show(tour.name).revision == 2


def _names(changes: list[object]) -> list[str]:
    return [getattr(change, "name", "") for change in changes]
