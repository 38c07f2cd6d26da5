"""Enabling and disabling a tour through the running engine: written where the
definitions are kept (the database), reloaded at once; read-only files refused.

The same engine path answers the API (``POST /tours/NAME/enable|disable``, and
``ControlClient.set_enabled``) and the MQTT ``tour/NAME/set`` topic (tested in
``tests/integrations``)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from scheduler.engine.control import ControlClient, ControlServer, ReadOnlySourceError
from scheduler.engine.sources import StoreSource
from scheduler.engine.testing import SITE, Rig
from scheduler.errors import ControlError, NotFoundError
from scheduler.protocol import GotoPreset
from scheduler.store import TourRepository, open_database
from scheduler.tour.loader import load_texts

from .test_engine import T0, WALK


@pytest.fixture
def stored(tmp_path: Path) -> Iterator[tuple[Rig, TourRepository]]:
    """A rig whose engine reads its site and the walk from a SQLite store."""
    rig = Rig({"site.yaml": SITE, "walk.yaml": WALK}, T0, start_engine=False)
    db = open_database(f"sqlite:///{tmp_path / 'bbv.sqlite'}", create=True)
    repo = TourRepository(db)
    texts = rig.source.texts
    repo.apply(load_texts(texts).definitions(), changed_by="test")
    rig.engine.source = StoreSource(repo, "the test store")
    rig.engine.start(threads=False)
    try:
        yield rig, repo
    finally:
        db.close()


def gotos(rig: Rig, after: float) -> list[int]:
    return [
        c.preset for t, c in rig.commands(1) if isinstance(c, GotoPreset) and t + rig.mono0 >= after
    ]


def test_disable_writes_the_store_and_the_tour_stops_at_once(
    stored: tuple[Rig, TourRepository],
) -> None:
    rig, repo = stored
    rig.run(15)  # into the walk: goto 2 at 10:00:00, goto 3 at :12
    assert "walk" in rig.engine.bundle.tours
    reply = rig.engine.set_enabled("walk", False, actor="ops@desk")
    assert reply["message"] == f"disabled tour walk (revision {reply['revision']})"
    assert (reply["kind"], reply["enabled"], reply["changed"]) == ("tour", False, True)
    assert repo.show("walk").enabled is False
    assert "walk" not in rig.engine.bundle.tours, "reloaded without waiting for the poll"
    after = rig.clock.monotonic()
    rig.run(60)
    assert gotos(rig, after) == [], "the walk sends nothing more"
    again = rig.engine.set_enabled("walk", False, actor="ops@desk")
    assert (again["changed"], again["message"]) == (
        False,
        f"tour walk was already disabled (revision {reply['revision']})",
    )
    back = rig.engine.set_enabled("walk", True, actor="ops@desk")
    assert back["changed"] and repo.show("walk").enabled is True
    on = rig.clock.monotonic()
    rig.run(30)
    assert gotos(rig, on), "the walk joined again where the calendar is"
    audited = [(e["actor"], e["action"]) for e in rig.records.audited]
    assert audited[-3:] == [
        ("ops@desk", "disable tour walk"),
        ("ops@desk", "disable tour walk"),
        ("ops@desk", "enable tour walk"),
    ]


def test_an_unknown_name_is_refused_by_the_store(stored: tuple[Rig, TourRepository]) -> None:
    rig, _ = stored
    with pytest.raises(NotFoundError, match="wlak"):
        rig.engine.set_enabled("wlak", False, actor="ops")


def test_definitions_from_files_are_read_only() -> None:
    rig = Rig({"site.yaml": SITE, "walk.yaml": WALK}, T0)
    with pytest.raises(ReadOnlySourceError, match="from test texts, which it cannot change"):
        rig.engine.set_enabled("walk", False, actor="ops")
    assert "walk" in rig.engine.bundle.tours


def test_the_api_and_its_client_switch_a_tour(stored: tuple[Rig, TourRepository]) -> None:
    rig, repo = stored
    server = ControlServer(rig.engine, "127.0.0.1", 0)
    server.start()
    try:
        client = ControlClient(*server.address, actor="ops@desk")
        answer = client.set_enabled("walk", False)
        assert (answer["name"], answer["enabled"], answer["changed"]) == ("walk", False, True)
        assert repo.show("walk").enabled is False
        assert client.set_enabled("walk", True)["enabled"] is True
        assert rig.records.audited[-1]["actor"] == "ops@desk via 127.0.0.1"
        with pytest.raises(ControlError, match="refused: no tour"):
            client.set_enabled("nothing-here", True)
    finally:
        server.stop()


def test_the_api_refuses_a_switch_of_files_with_409() -> None:
    import http.client
    import json

    rig = Rig({"site.yaml": SITE, "walk.yaml": WALK}, T0)
    server = ControlServer(rig.engine, "127.0.0.1", 0)
    server.start()
    try:
        conn = http.client.HTTPConnection(*server.address, timeout=5)
        conn.request("POST", "/tours/walk/disable", "{}", {"Content-Type": "application/json"})
        resp = conn.getresponse()
        body = json.loads(resp.read())
        conn.close()
    finally:
        server.stop()
    assert resp.status == 409
    assert "cannot change: edit the files" in body["error"]
