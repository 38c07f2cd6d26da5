"""Database fixtures: every store test runs once on SQLite and once on PostgreSQL.

SQLite gets a file in the test's tmp directory. PostgreSQL (``BBV_TEST_PG_URL``) gets a
schema of its own per test, selected through ``search_path`` and dropped afterwards, so
tests repeat cleanly and can run while others use the same database.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.engine import Engine, make_url

from scheduler.store import Database, open_database
from scheduler.testing import FakeClock


def pg_url() -> str | None:
    return os.environ.get("BBV_TEST_PG_URL") or None


BACKENDS = [
    pytest.param("sqlite", id="sqlite"),
    pytest.param("postgresql", id="postgresql", marks=pytest.mark.pg),
]


@pytest.fixture(scope="session")
def pg_admin() -> Iterator[Engine]:
    """An autocommit engine on the PostgreSQL test database, or a skip saying why."""
    url = pg_url()
    if url is None:
        pytest.skip("BBV_TEST_PG_URL is not set; PostgreSQL contract tests skipped")
    engine = create_engine(url, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 3})
    try:
        with engine.connect() as connection:
            connection.execute(text("SELECT 1"))
    except Exception as err:  # any failure to connect means: no server to test against
        engine.dispose()
        reason = str(getattr(err, "orig", err)).strip().splitlines()[0]
        pytest.skip(f"no PostgreSQL server answers at {url}: {reason}")
    yield engine
    engine.dispose()


def _pg_schema_url(admin: Engine) -> Iterator[str]:
    schema = f"bbv_test_{uuid.uuid4().hex[:12]}"
    with admin.connect() as connection:
        connection.execute(text(f'CREATE SCHEMA "{schema}"'))
    url = make_url(str(pg_url())).update_query_dict({"options": f"-csearch_path={schema}"})
    try:
        yield url.render_as_string(hide_password=False)
    finally:
        with admin.connect() as connection:
            connection.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))


@pytest.fixture(params=BACKENDS)
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """An empty database of each backend."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'store.sqlite'}"
        return
    yield from _pg_schema_url(request.getfixturevalue("pg_admin"))


@pytest.fixture
def pg_db_url(pg_admin: Engine) -> Iterator[str]:
    """An empty PostgreSQL schema, for the tests that are about PostgreSQL itself."""
    yield from _pg_schema_url(pg_admin)


@pytest.fixture
def db(db_url: str) -> Iterator[Database]:
    """A database with the schema at head."""
    database = open_database(db_url, busy_timeout=5.0)
    yield database
    database.close()


@pytest.fixture
def store_clock() -> FakeClock:
    return FakeClock()
