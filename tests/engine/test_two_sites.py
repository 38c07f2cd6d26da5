"""Two sites in one database, each with a bus called ``main`` on a line of its own.

Real processes, as in :mod:`tests.engine.test_processes`: each site's line is a
``bbv simulate`` on a pty, each site an engine run from its own files, the database
one SQLite file (or one PostgreSQL database of the test's own). Site ``north`` is
killed with its wash ON; then ``south`` starts and stops, and then ``north`` again.
The relay journal must lead every OFF to the line it was switched on over: ``south``
neither sends ``north``'s OFF on its own line nor closes ``north``'s entry, and
``north`` still finds its entry and switches its wash OFF on its own line.
"""

from __future__ import annotations

import os
import signal
import textwrap
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from scheduler.store import Journal, open_database

from .test_processes import WASH_NOW, Child, Sim, pg_engine_url, spawn, walk_routines

pytestmark = pytest.mark.slow

__all__ = ["pg_engine_url"]  # the fixture, for the PostgreSQL variant

SITE = """\
site:
  name: {name}
  timezone: UTC
  location: {{latitude: 51.5, longitude: 0.0}}
  defaults: {{resume_after: 20s, transit: 0s, relay_limits: {{wash: 10s}}}}
  buses:
    main: {{port: "{port}"}}
  cameras:
    gate: {{address: 1, home: 1, wash_preset: 20}}
    quay: {{address: 2, home: 1}}
"""


@pytest.fixture
def sims() -> Iterator[tuple[Sim, Sim]]:
    north, south = Sim(), Sim()
    yield north, south
    for sim in (north, south):
        sim.child.stop()


@pytest.fixture
def children() -> Iterator[list[Child]]:
    made: list[Child] = []
    yield made
    for child in made:
        child.stop()


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.pg)])
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    return str(request.getfixturevalue("pg_engine_url"))


def site(folder: Path, name: str, port: str, routines: str) -> Path:
    folder.mkdir(parents=True)
    (folder / "site.yaml").write_text(SITE.format(name=name, port=port))
    (folder / "routines.yaml").write_text(textwrap.dedent(routines))
    return folder


def engine(tmp_path: Path, folder: Path, db_url: str, children: list[Child]) -> Child:
    args = ["run", "--tours", str(folder), "--db", db_url, "--no-live", "--no-api"]
    child = spawn(args, env={"XDG_DATA_HOME": str(tmp_path / "data")})
    children.append(child)
    return child


def open_entries(db_url: str) -> list[tuple[str, str, int, int]]:
    with open_database(db_url) as db:
        return [(e.site, e.bus, e.address, e.aux) for e in Journal(db).open_entries()]


def offs(sim: Sim, after: float = 0.0) -> list[float]:
    return [t for t, e in sim.events() if e["command"].startswith("aux ") and t > after]


def test_a_site_starting_leaves_another_site_s_relays_of_a_same_named_bus_alone(
    tmp_path: Path, sims: tuple[Sim, Sim], children: list[Child], db_url: str
) -> None:
    north_line, south_line = sims
    at = (datetime.now(UTC) - timedelta(minutes=1)).strftime("%H:%M")
    north = site(tmp_path / "north", "north", north_line.url, WASH_NOW.format(at=at))
    south = site(tmp_path / "south", "south", south_line.url, walk_routines())

    first = engine(tmp_path, north, db_url, children)
    on = north_line.wait_command(1, "aux wash on", 20)
    os.kill(first.proc.pid, signal.SIGKILL)  # the wash lasts 8 s: killed in the middle
    first.proc.wait(timeout=5)
    assert open_entries(db_url) == [("north", "main", 1, 3)]

    other = engine(tmp_path, south, db_url, children)
    other.wait_line(lambda line: "running site south" in line, 20)
    south_line.wait_command(1, "goto 2", 10)  # south drives its own line
    other.proc.send_signal(signal.SIGTERM)
    assert other.proc.wait(timeout=10) == 0
    # Its shutdown ends with the cameras going home: everything it sent is in by then.
    south_line.wait_command(1, "goto 1", 5)
    assert offs(south_line) == [], "no OFF of north's relay on south's line"
    assert "relay(s) were left ON" not in other.text()
    assert open_entries(db_url) == [("north", "main", 1, 3)], "north's entry stays open"

    again = engine(tmp_path, north, db_url, children)
    again.wait_line(lambda line: "1 relay(s) were left ON: switched OFF" in line, 20)
    north_line.wait_command(1, "aux wash off", 5, after=on)
    again.proc.send_signal(signal.SIGTERM)
    assert again.proc.wait(timeout=10) == 0
    north_line.wait_command(1, "goto 1", 5, after=on)
    assert open_entries(db_url) == [], "north closed its entry once its OFF had left"
    assert offs(south_line) == []
