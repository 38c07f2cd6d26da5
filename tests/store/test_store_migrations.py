"""Migrations on both backends: up, down, agreement with the models, version guards."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Column, Integer, MetaData, inspect, text

from scheduler.errors import SchemaTooNewError, SchemaTooOldError
from scheduler.store import Database, open_database, schema
from scheduler.store.db import alembic_config, migrations_dir
from scheduler.store.models import Base

TABLES = {
    "definitions",
    "definition_revisions",
    "sites",
    "buses",
    "cameras",
    "runs",
    "audit_log",
    "relay_journal",
    "engine_leases",
    "bus_lines",
}


def _tables(db: Database) -> set[str]:
    with db.connect() as connection:
        return set(inspect(connection).get_table_names()) - {"alembic_version"}


def _diff(db: Database, metadata: MetaData) -> list[object]:
    with db.connect() as connection:
        context = MigrationContext.configure(
            connection, opts={"compare_type": True, "target_metadata": metadata}
        )
        return list(compare_metadata(context, metadata))


def test_migrations_directory_is_found_with_a_single_head() -> None:
    where = migrations_dir()
    assert (where / "env.py").is_file()
    scripts = ScriptDirectory.from_config(alembic_config())
    assert len(scripts.get_heads()) == 1, "the chain must not fork"
    chain = list(scripts.walk_revisions())
    assert chain[-1].down_revision is None, "the chain starts at one initial migration"


def test_the_fast_path_knows_the_newest_migration() -> None:
    assert schema.head_revision() == schema.HEAD_REVISION


def test_a_database_at_the_head_opens_without_loading_alembic(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    open_database(url).close()
    probe = (
        "import sys; from scheduler.store import open_database; "
        f"open_database({url!r}).close(); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'alembic'))"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], check=False, capture_output=True, text=True
    )
    assert (done.returncode, done.stdout) == (0, "[]\n"), done.stderr


def test_an_empty_database_is_created_on_first_use(db_url: str) -> None:
    with open_database(db_url) as db:
        assert schema.current_revision(db) == schema.head_revision()
        assert _tables(db) == TABLES


def test_migrations_go_down_to_nothing_and_up_again(db: Database) -> None:
    before, after = schema.downgrade(db, "base")
    assert (before, after) == (schema.head_revision(), None)
    assert _tables(db) == set()
    before, after = schema.upgrade(db)
    assert (before, after) == (None, schema.head_revision())
    assert _tables(db) == TABLES


def test_models_and_migrations_agree(db: Database) -> None:
    assert _diff(db, Base.metadata) == []


def test_the_agreement_check_sees_a_difference(db: Database) -> None:
    # Without this, an empty diff could mean a comparison that compares nothing.
    changed = MetaData(naming_convention=Base.metadata.naming_convention)
    for table in Base.metadata.tables.values():
        table.to_metadata(changed)
    changed.tables["runs"].append_column(Column("extra", Integer))
    assert any("extra" in repr(item) for item in _diff(db, changed))


def test_a_database_newer_than_the_code_is_refused(db: Database) -> None:
    with db.connect() as connection:
        connection.execute(text("UPDATE alembic_version SET version_num = 'ffff9999'"))
        connection.commit()
    with pytest.raises(SchemaTooNewError, match=r"ffff9999.*newer than this bbv"):
        schema.ensure_schema(db)
    with pytest.raises(SchemaTooNewError):
        schema.upgrade(db)


def test_a_database_behind_the_code_is_not_upgraded_silently(
    db: Database, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Pretend the code has a migration newer than the newest there is.
    current = schema.head_revision()
    newer = f"{int(current) + 1:04}"
    monkeypatch.setattr(schema, "head_revision", lambda: newer)
    monkeypatch.setattr(schema, "HEAD_REVISION", newer)
    with pytest.raises(SchemaTooOldError, match=rf"{current}.*needs {newer}.*bbv db upgrade"):
        schema.ensure_schema(db)


def test_sqlite_runs_in_wal_mode_with_foreign_keys(tmp_path: Path) -> None:
    with open_database(f"sqlite:///{tmp_path / 'x.sqlite'}") as db, db.connect() as connection:
        assert connection.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert connection.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1


@pytest.mark.pg
def test_postgresql_tables_live_in_the_test_schema(pg_db_url: str) -> None:
    with open_database(pg_db_url) as db, db.connect() as connection:
        where = connection.execute(text("SELECT current_schema()")).scalar()
        in_public = inspect(connection).get_table_names(schema="public")
    assert str(where).startswith("bbv_test_")
    assert not TABLES & set(in_public)


def test_relay_schedules_stored_as_jobs_become_relays_and_go_back(db: Database) -> None:
    # What a database written before revision 0003 holds: a relay schedule as a job.
    from datetime import UTC, datetime

    from sqlalchemy import insert, select

    from scheduler.store.models import DefinitionRow, RevisionRow, RunRow

    schema.downgrade(db, "0002")
    at = datetime(2026, 12, 1, tzinfo=UTC)
    documents = {"yard-lights": {"type": "relay", "aux": "lights"}, "rinse": {"steps": []}}
    with db.transaction(write=True) as session:
        for name, document in documents.items():
            row = {"kind": "job", "name": name, "document": document, "cameras": ["gate"]}
            row |= {"schedule": "", "enabled": True, "changed_by": "ops", "changed_at": at}
            session.execute(insert(DefinitionRow).values(**row, revision=1))
            session.execute(insert(RevisionRow).values(**row, revision=1, action="create"))
            session.execute(
                insert(RunRow).values(kind="job", name=name, camera="gate", started_at=at)
            )

    def kinds() -> list[set[tuple[str, str]]]:
        with db.transaction() as session:
            return [
                {(kind, name) for kind, name in session.execute(select(table.kind, table.name))}
                for table in (DefinitionRow, RevisionRow, RunRow)
            ]

    schema.upgrade(db)
    assert kinds() == [{("relay", "yard-lights"), ("job", "rinse")}] * 3
    schema.downgrade(db, "0002")
    assert kinds() == [{("job", "yard-lights"), ("job", "rinse")}] * 3
    schema.upgrade(db)


def _legacy_rows(db: Database) -> None:
    """What a database at revision 0003 holds after a crash: bus lines keyed by bus name
    (two buses noted on one line), open and closed journal entries of them, one of a
    bus no line was noted for, and a run left open."""
    from datetime import UTC, datetime, timedelta

    at = datetime(2026, 12, 1, tzinfo=UTC)
    lines = [
        ("main", "socket://10.0.0.5:4001", "cctv1:100", at),
        ("yard", "/dev/serial/by-id/usb-FTDI-if00", "cctv2:7", at),
        ("spare", "socket://10.0.0.5:4001/", "cctv1:90", at - timedelta(days=1)),
    ]
    entries = [("main", 1, 3, None), ("yard", 4, 2, at), ("gone", 2, 3, None)]
    with db.connect() as connection:
        for bus, port, engine, since in lines:
            connection.execute(
                text(
                    "INSERT INTO bus_lines (bus, port, baud, format, gap_s, address_gap_s,"
                    " engine, since) VALUES (:bus, :port, 9600, '8N1', 0, 0.05, :engine, :since)"
                ),
                {"bus": bus, "port": port, "engine": engine, "since": since},
            )
        for bus, address, aux, off in entries:
            connection.execute(
                text(
                    "INSERT INTO relay_journal (bus, address, aux, tag, on_since, off_at)"
                    " VALUES (:bus, :address, :aux, 'wash', :at, :off)"
                ),
                {"bus": bus, "address": address, "aux": aux, "at": at, "off": off},
            )
        connection.execute(
            text(
                "INSERT INTO runs (kind, name, camera, bus, started_at)"
                " VALUES ('tour', 'night', 'gate', 'main', :at)"
            ),
            {"at": at},
        )
        connection.commit()


def _stored_site(db: Database, name: str) -> None:
    from datetime import UTC, datetime

    from sqlalchemy import insert

    from scheduler.store.models import DefinitionRow, SiteRow

    at = datetime(2026, 12, 1, tzinfo=UTC)
    with db.transaction(write=True) as session:
        row = {"kind": "site", "name": name, "document": {}, "cameras": [], "schedule": ""}
        row |= {"enabled": True, "changed_by": "ops", "changed_at": at, "revision": 1}
        definition = session.execute(
            insert(DefinitionRow).values(**row).returning(DefinitionRow.id)
        ).scalar_one()
        session.execute(insert(SiteRow).values(definition_id=definition, name=name))


@pytest.mark.parametrize("sites", [["harbour"], [], ["harbour", "quarry"]])
def test_journal_entries_bus_lines_and_runs_get_their_line_and_site_and_go_back(
    db: Database, sites: list[str]
) -> None:
    from sqlalchemy import select

    from scheduler.store.models import BusLineRow, RelayRow, RunRow

    schema.downgrade(db, "0003")
    for name in sites:
        _stored_site(db, name)
    _legacy_rows(db)
    schema.upgrade(db)
    site = sites[0] if len(sites) == 1 else ""  # several sites, or none: not known
    with db.transaction() as session:
        entries = {(r.bus, r.address): (r.site, r.line) for r in session.scalars(select(RelayRow))}
        lines = {
            (r.site, r.line): (r.bus, r.host, r.baud) for r in session.scalars(select(BusLineRow))
        }
        runs = list(session.scalars(select(RunRow.site)))
    assert entries == {
        ("main", 1): (site, "tcp://10.0.0.5:4001"),
        ("yard", 4): (site, "/dev/serial/by-id/usb-FTDI-if00"),  # as named: not resolved
        ("gone", 2): (site, ""),  # no line noted for its bus: not known
    }
    assert runs == [site]
    # main and spare were noted on one line: the newer note stands.
    assert lines == {
        (site, "tcp://10.0.0.5:4001"): ("main", "cctv1", 9600),
        (site, "/dev/serial/by-id/usb-FTDI-if00"): ("yard", "cctv2", 9600),
    }
    schema.downgrade(db, "0003")
    with db.connect() as connection:
        back = connection.execute(text("SELECT bus, port FROM bus_lines ORDER BY bus")).all()
        columns = {c["name"] for c in inspect(connection).get_columns("relay_journal")}
        buses = connection.execute(text("SELECT bus FROM relay_journal ORDER BY bus")).all()
    assert [tuple(row) for row in back] == [
        ("main", "socket://10.0.0.5:4001"),
        ("yard", "/dev/serial/by-id/usb-FTDI-if00"),
    ]
    assert not {"site", "line"} & columns
    with db.connect() as connection:
        assert "site" not in {c["name"] for c in inspect(connection).get_columns("runs")}
    assert [row[0] for row in buses] == ["gone", "main", "yard"]
    schema.upgrade(db)


def test_alarms_are_a_kind_of_their_own_and_go_with_a_downgrade(db: Database) -> None:
    from datetime import UTC, datetime

    from sqlalchemy import insert, select

    from scheduler.errors import StoreError
    from scheduler.store.models import DefinitionRow, RevisionRow

    at = datetime(2026, 12, 1, tzinfo=UTC)
    row = {"kind": "alarm", "name": "gate-pir", "document": {}, "cameras": ["gate"]}
    row |= {"schedule": "", "enabled": True, "changed_by": "ops", "changed_at": at}
    tour = {**row, "kind": "tour", "name": "walk"}

    def store(*rows: dict[str, object]) -> None:
        with db.transaction(write=True) as session:
            for one in rows:
                session.execute(insert(DefinitionRow).values(**one, revision=1))
                session.execute(insert(RevisionRow).values(**one, revision=1, action="create"))

    def kinds() -> list[set[tuple[str, str]]]:
        with db.transaction() as session:
            return [
                {(kind, name) for kind, name in session.execute(select(table.kind, table.name))}
                for table in (DefinitionRow, RevisionRow)
            ]

    store(row, tour)
    assert kinds() == [{("alarm", "gate-pir"), ("tour", "walk")}] * 2
    schema.downgrade(db, "0004")
    # An engine of 0004 cannot read an alarm: the rows go, the tour stays.
    assert kinds() == [{("tour", "walk")}] * 2
    with pytest.raises(StoreError, match="ck_definitions_kind"):
        store(row)  # 0004's check refuses the kind
    schema.upgrade(db)
    store(row)
    assert kinds() == [{("alarm", "gate-pir"), ("tour", "walk")}] * 2
