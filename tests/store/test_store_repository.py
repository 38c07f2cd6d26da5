"""The repository contract, on SQLite and PostgreSQL, with definitions built by hand.

(The tour loader's cross checks are exercised in test_tours_roundtrip.py; here the
validator is either absent or a stand-in whose verdict the test controls.)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pytest
from sqlalchemy import func, select
from store_specs import site, tour

from scheduler.errors import ConflictError, NotFoundError, StoreError, ValidationError
from scheduler.store import Database, Spec, TourRepository
from scheduler.store.models import CameraRow, DefinitionRow, RevisionRow
from scheduler.testing import FakeClock

ME = "ops@host"
Docs = Sequence[tuple[str, dict[str, Any]]]


def _plain(db: Database, clock: FakeClock | None = None) -> TourRepository:
    """A repository that trusts its definitions (no tour loader behind it)."""
    return TourRepository(db, clock=clock, validator=None, next_runs=None)


@pytest.fixture
def repo(db: Database, store_clock: FakeClock) -> TourRepository:
    return _plain(db, store_clock)


def _counts(db: Database) -> tuple[int, int, int]:
    with db.transaction() as session:
        return (
            session.scalar(select(func.count(DefinitionRow.id))) or 0,
            session.scalar(select(func.count(RevisionRow.id))) or 0,
            session.scalar(select(func.count(CameraRow.id))) or 0,
        )


def _names(changes: Sequence[Any]) -> list[str]:
    return [change.name for change in changes]


# --- apply -----------------------------------------------------------------------------


def test_first_apply_creates_everything_at_revision_one(repo: TourRepository) -> None:
    report = repo.apply([site(), tour("night", "gate"), tour("day", "quay")], changed_by=ME)
    assert _names(report.created) == ["harbour", "night", "day"]
    assert [c.revision for c in report.created] == [1, 1, 1]
    assert report.changed == report.unchanged == report.pruned == []
    listed = repo.definitions()
    assert [(d.kind, d.name, d.revision) for d in listed] == [
        ("site", "harbour", 1),
        ("tour", "day", 1),
        ("tour", "night", 1),
    ]
    assert repo.show("night").changed_by == ME


def test_applying_the_same_again_changes_nothing(repo: TourRepository, db: Database) -> None:
    definitions = [site(), tour("night", "gate")]
    repo.apply(definitions, changed_by=ME)
    before = _counts(db)
    report = repo.apply(definitions, changed_by="someone@else")
    assert report.writes == 0
    assert _names(report.unchanged) == ["harbour", "night"]
    assert _counts(db) == before
    assert repo.show("night").changed_by == ME


def test_a_change_bumps_the_revision_and_shows_a_short_diff(repo: TourRepository) -> None:
    repo.apply([tour("night", "gate", dwell="10s")], changed_by=ME)
    report = repo.apply([tour("night", "gate", dwell="15s")], changed_by=ME)
    (change,) = report.changed
    assert change.revision == 2
    assert change.diff == ['~ steps[0].dwell: "10s" -> "15s"', '~ steps[1].dwell: "10s" -> "15s"']
    assert repo.show("night").document["steps"][0]["dwell"] == "15s"


def test_dry_run_reports_without_writing(repo: TourRepository, db: Database) -> None:
    repo.apply([tour("night", "gate")], changed_by=ME)
    before = _counts(db)
    report = repo.apply(
        [tour("night", "gate", dwell="5s"), tour("day", "quay")],
        changed_by=ME,
        dry_run=True,
        prune=True,
    )
    assert report.dry_run
    assert (_names(report.created), _names(report.changed)) == (["day"], ["night"])
    assert _counts(db) == before
    assert repo.show("night").revision == 1


def test_prune_deletes_what_the_files_no_longer_hold(repo: TourRepository) -> None:
    repo.apply([site(), tour("night", "gate"), tour("old", "gate")], changed_by=ME)
    kept = repo.apply([site(), tour("night", "gate")], changed_by=ME)
    assert kept.pruned == [], "without --prune, nothing is deleted"
    report = repo.apply([site(), tour("night", "gate")], changed_by=ME, prune=True)
    assert [(c.name, c.revision) for c in report.pruned] == [("old", 2)]
    assert [d.name for d in repo.definitions(kind="tour")] == ["night"]
    assert [h.action for h in repo.history("old")] == ["create", "delete"]


def test_a_definition_given_twice_is_refused(repo: TourRepository) -> None:
    with pytest.raises(ValidationError, match="tour night is defined twice"):
        repo.apply([tour("night", "gate"), tour("night", "quay")], changed_by=ME)


# --- all or nothing --------------------------------------------------------------------


def test_a_rejected_set_writes_nothing(db: Database, store_clock: FakeClock) -> None:
    def validator(
        documents: Sequence[tuple[str, dict[str, Any]]], now: object = None
    ) -> list[Spec]:
        names = [doc["name"] for _, doc in documents]
        if "bad" in names:
            raise ValidationError(["tours.yaml:3:5: tours.bad.steps: needs a step"])
        return [Spec(kind, doc["name"], doc, [], "checked") for kind, doc in documents]

    repo = TourRepository(db, clock=store_clock, validator=validator, next_runs=None)
    repo.apply([site(), tour("night", "gate")], changed_by=ME)
    before = _counts(db)
    with pytest.raises(ValidationError, match="needs a step"):
        repo.apply(
            [site(), tour("night", "gate", dwell="1s"), tour("new", "quay"), tour("bad")],
            changed_by=ME,
        )
    assert _counts(db) == before
    assert repo.show("night").revision == 1
    # The validator's view of cameras and schedule is what gets stored.
    assert repo.show("night").schedule == "checked"


def test_a_failure_half_way_through_the_writes_rolls_everything_back(
    repo: TourRepository, db: Database
) -> None:
    repo.apply([site(), tour("night", "gate")], changed_by=ME)
    before = _counts(db)
    # Two cameras on one address: the tours are written first, then the site's cameras
    # fail on the unique key; the tours written before must go too.
    clash = site(cameras={"gate": 1, "quay": 1})
    with pytest.raises(StoreError, match="buses and cameras clash"):
        repo.apply([tour("night", "gate", dwell="3s"), tour("new", "gate"), clash], changed_by=ME)
    assert _counts(db) == before
    assert [c.address for c in repo.cameras()] == [1, 2]


# --- enable, disable, delete, history, rollback ---------------------------------------


def test_disable_and_enable_are_revisions_and_survive_an_apply(repo: TourRepository) -> None:
    repo.apply([tour("night", "gate")], changed_by=ME)
    disabled = repo.set_enabled("night", False, changed_by="nightshift@host")
    assert (disabled.enabled, disabled.revision) == (False, 2)
    again = repo.set_enabled("night", False, changed_by=ME)
    assert again.revision == 2, "disabling a disabled tour is not a new revision"
    report = repo.apply([tour("night", "gate")], changed_by=ME)
    assert _names(report.unchanged) == ["night"]
    assert repo.show("night").enabled is False, "an apply keeps the operator's switch"
    assert repo.set_enabled("night", True, changed_by=ME).revision == 3
    assert [h.action for h in repo.history("night")] == ["create", "disable", "enable"]
    assert [d.name for d in repo.enabled_definitions()] == ["night"]


def test_a_site_cannot_be_disabled(repo: TourRepository) -> None:
    repo.apply([site()], changed_by=ME)
    with pytest.raises(StoreError, match="site harbour cannot be disabled"):
        repo.set_enabled("harbour", False, changed_by=ME)


def test_history_lists_every_revision_with_who_when_and_diff(
    repo: TourRepository, store_clock: FakeClock
) -> None:
    repo.apply([tour("night", "gate", dwell="10s")], changed_by="alice@a")
    store_clock.advance(60)
    repo.apply([tour("night", "gate", dwell="20s")], changed_by="bob@b")
    store_clock.advance(60)
    repo.delete("night", changed_by="carol@c")
    history = repo.history("night")
    assert [(h.revision, h.action, h.changed_by) for h in history] == [
        (1, "create", "alice@a"),
        (2, "change", "bob@b"),
        (3, "delete", "carol@c"),
    ]
    assert [(h.changed_at - history[0].changed_at).total_seconds() for h in history] == [
        0,
        60,
        120,
    ]
    assert history[0].changed_at.tzinfo is not None
    assert history[1].diff[0] == '~ steps[0].dwell: "10s" -> "20s"'
    with pytest.raises(NotFoundError):
        repo.show("night")


def test_rollback_makes_an_old_revision_current_as_a_new_one(repo: TourRepository) -> None:
    repo.apply([tour("night", "gate", dwell="10s")], changed_by=ME)
    repo.apply([tour("night", "gate", dwell="20s")], changed_by=ME)
    change = repo.rollback("night", 1, changed_by=ME)
    assert change.revision == 3
    shown = repo.show("night")
    assert (shown.revision, shown.document["steps"][0]["dwell"]) == (3, "10s")
    (last,) = repo.history("night")[-1:]
    assert (last.action, last.note) == ("rollback", "rolled back to revision 1")
    assert repo.rollback("night", 1, changed_by=ME).revision == 3, "already there: no-op"


def test_rollback_restores_a_deleted_definition(repo: TourRepository) -> None:
    repo.apply([tour("night", "gate")], changed_by=ME)
    repo.delete("night", changed_by=ME)
    with pytest.raises(NotFoundError, match="revision 2 of tour night is its deletion"):
        repo.rollback("night", 2, changed_by=ME)
    assert repo.rollback("night", 1, changed_by=ME).revision == 3
    assert repo.show("night").revision == 3


def test_a_deleted_definition_is_named_as_deleted_with_the_way_back(
    repo: TourRepository,
) -> None:
    repo.apply([tour("night", "gate"), tour("day", "gate")], changed_by=ME)
    repo.set_enabled("night", False, changed_by=ME)
    repo.delete("night", changed_by=ME)
    message = (
        "tour night was deleted (revision 3); `bbv tour history night` lists what it was, "
        "`bbv tour rollback night --to 2` restores it"
    )
    for attempt in (
        lambda: repo.show("night"),
        lambda: repo.set_enabled("night", True, changed_by=ME),
        lambda: repo.delete("night", changed_by=ME),
    ):
        with pytest.raises(NotFoundError) as caught:
            attempt()
        assert str(caught.value) == message
    with pytest.raises(NotFoundError, match=r"^no job named 'night'$"):
        repo.show("night", kind="job")


@pytest.mark.parametrize(
    ("name", "revision", "message"),
    [
        ("night", 7, r"tour night has no revision 7 \(it has revisions 1-2\)"),
        ("nite", 1, r"no tour, job or site named 'nite'; did you mean 'night'\?"),
        ("zzz", 1, r"no tour, job or site named 'zzz'$"),
    ],
    ids=["unknown revision names those there are", "typo gets a suggestion", "no suggestion"],
)
def test_rollback_to_something_that_does_not_exist(
    repo: TourRepository, name: str, revision: int, message: str
) -> None:
    repo.apply([tour("night", "gate", dwell="1s")], changed_by=ME)
    repo.apply([tour("night", "gate", dwell="2s")], changed_by=ME)
    with pytest.raises(NotFoundError, match=message):
        repo.rollback(name, revision, changed_by=ME)


def test_a_name_shared_by_two_kinds_must_be_told_apart(repo: TourRepository) -> None:
    repo.apply([site("harbour"), tour("harbour", "gate")], changed_by=ME)
    with pytest.raises(NotFoundError, match="'harbour' names a site and a tour; say which"):
        repo.show("harbour")
    assert repo.show("harbour", kind="tour").kind == "tour"


def test_a_recreated_definition_continues_its_numbering(repo: TourRepository) -> None:
    repo.apply([tour("night", "gate")], changed_by=ME)
    repo.delete("night", changed_by=ME)
    report = repo.apply([tour("night", "gate")], changed_by=ME)
    assert report.created[0].revision == 3
    assert [h.revision for h in repo.history("night")] == [1, 2, 3]


def test_deleting_a_site_that_tours_use_is_refused_naming_them(
    db: Database, store_clock: FakeClock
) -> None:
    repo = _plain(db, store_clock)
    repo.apply([site(), tour("night", "gate"), tour("day", "gate")], changed_by=ME)
    with pytest.raises(ValidationError) as caught:
        repo.delete("harbour", changed_by=ME)
    assert str(caught.value) == (
        "site harbour cannot be deleted while 2 definitions use it (day, night); delete them first"
    )
    assert repo.show("harbour").revision == 1


def test_a_second_site_is_refused_unless_it_replaces_the_first(
    db: Database, store_clock: FakeClock
) -> None:
    repo = _plain(db, store_clock)
    repo.apply([site(), tour("night", "gate")], changed_by=ME)
    with pytest.raises(ValidationError) as caught:
        repo.apply([site("marina"), tour("night", "gate")], changed_by=ME)
    assert str(caught.value) == (
        "site marina: the database holds site harbour, and one database serves one site; "
        "apply with --prune to replace it, or use the stored site's name"
    )
    assert _counts(db) == (2, 2, 2)
    report = repo.apply([site("marina"), tour("night", "gate")], changed_by=ME, prune=True)
    assert (_names(report.created), _names(report.pruned)) == (["marina"], ["harbour"])


def test_the_last_definition_left_may_be_the_site_and_goes_too(
    db: Database, store_clock: FakeClock
) -> None:
    def validator(documents: Docs, now: object = None) -> list[Spec]:
        # The tour loader refuses a set without its one site, as a set of nothing is.
        if not any(kind == "site" for kind, _ in documents):
            raise ValidationError(["expected one site document, got 0"])
        return [Spec(kind, doc["name"], doc) for kind, doc in documents]

    repo = TourRepository(db, clock=store_clock, validator=validator, next_runs=None)
    repo.apply([site(), tour("night", "gate")], changed_by=ME)
    repo.delete("night", changed_by=ME)
    assert repo.delete("harbour", changed_by=ME).revision == 2
    assert repo.definitions() == []
    assert _counts(db) == (0, 4, 0)


# --- the site tree, change detection -------------------------------------------------


def test_cameras_follow_the_site_document(repo: TourRepository) -> None:
    repo.apply([site(cameras={"gate": 1, "quay": 2})], changed_by=ME)
    assert [(c.name, c.bus, c.address, c.port) for c in repo.cameras()] == [
        ("gate", "main", 1, "sim://main"),
        ("quay", "main", 2, "sim://main"),
    ]
    repo.apply([site(cameras={"gate": 5, "mast": 6})], changed_by=ME)
    assert [(c.name, c.address) for c in repo.cameras()] == [("gate", 5), ("mast", 6)]
    repo.delete("harbour", changed_by=ME)
    assert repo.cameras() == []


def test_generation_grows_with_every_change_and_only_then(repo: TourRepository) -> None:
    seen = [repo.generation()]
    repo.apply([tour("night", "gate")], changed_by=ME)
    seen.append(repo.generation())
    repo.apply([tour("night", "gate")], changed_by=ME)
    seen.append(repo.generation())
    repo.set_enabled("night", False, changed_by=ME)
    seen.append(repo.generation())
    assert seen == [0, 1, 1, 2]


# --- stale writers -------------------------------------------------------------------


def test_a_stale_write_never_overwrites(db: Database, store_clock: FakeClock) -> None:
    """Another writer commits while this one validates its plan: this one must not land."""
    _plain(db, store_clock).apply([tour("night", "gate", dwell="1s")], changed_by=ME)
    other = _plain(db, store_clock)

    def interleave(documents: Docs, now: object = None) -> list[Spec]:
        other.apply([tour("night", "gate", dwell="2s")], changed_by="other@host")
        return [Spec(kind, doc["name"], doc) for kind, doc in documents]

    mine = TourRepository(db, clock=store_clock, validator=interleave, next_runs=None)
    with pytest.raises(ConflictError, match="tour night was changed by another writer"):
        mine.apply([tour("night", "gate", dwell="3s"), tour("day", "quay")], changed_by=ME)
    history = _plain(db).history("night")
    assert [(h.revision, h.document["steps"][0]["dwell"]) for h in history] == [
        (1, "1s"),
        (2, "2s"),
    ]
    assert [d.name for d in _plain(db).definitions()] == ["night"], "nothing of mine landed"


@pytest.mark.parametrize(
    "race",
    ["created", "deleted"],
    ids=["a definition created meanwhile", "a definition deleted meanwhile"],
)
def test_a_definition_that_appears_or_vanishes_meanwhile_is_a_conflict(
    db: Database, store_clock: FakeClock, race: str
) -> None:
    if race == "deleted":
        _plain(db, store_clock).apply([tour("day", "quay")], changed_by=ME)
    other = _plain(db, store_clock)

    def interleave(documents: Docs, now: object = None) -> list[Spec]:
        if race == "created":
            other.apply([tour("day", "quay")], changed_by="other@host")
        else:
            other.delete("day", changed_by="other@host")
        return [Spec(kind, doc["name"], doc) for kind, doc in documents]

    mine = TourRepository(db, clock=store_clock, validator=interleave, next_runs=None)
    with pytest.raises(ConflictError, match=f"tour day was {race} by another writer"):
        mine.apply([tour("night", "gate")], changed_by=ME)


def test_concurrent_applies_lose_nothing(db_url: str, db: Database) -> None:
    """Four writers at once, each on its own connection pool, each a different dwell."""
    import threading

    from scheduler.store import open_database

    _plain(db).apply([tour("night", "gate", dwell="0s")], changed_by=ME)
    barrier = threading.Barrier(4)
    results: dict[str, object] = {}

    def write(dwell: str) -> None:
        with open_database(db_url) as own:
            repo = _plain(own)
            barrier.wait(timeout=10)
            try:
                results[dwell] = repo.apply([tour("night", "gate", dwell=dwell)], changed_by=dwell)
            except ConflictError as err:
                results[dwell] = err

    threads = [threading.Thread(target=write, args=(f"{n}s",)) for n in range(1, 5)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    assert len(results) == 4, "every writer finished"
    history = _plain(db).history("night")
    landed = [h.changed_by for h in history[1:]]
    won = {dwell for dwell, result in results.items() if not isinstance(result, ConflictError)}
    assert set(landed) == won, "every writer that was told it landed is in the history"
    assert len(landed) == len(won), "and only once"
    assert [h.revision for h in history] == list(range(1, len(history) + 1))
    assert repo_show_dwell(db) == history[-1].document["steps"][0]["dwell"]
    assert won, "at least one writer landed"


def repo_show_dwell(db: Database) -> str:
    return str(_plain(db).show("night").document["steps"][0]["dwell"])
