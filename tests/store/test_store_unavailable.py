"""A database that is down, locked, missing or misnamed: one clear error, nothing written."""

from __future__ import annotations

import os
import sqlite3
import time
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import text
from store_specs import tour

from scheduler.errors import DatabaseUnavailableError, StoreError
from scheduler.store import Database, TourRepository, default_url, open_database, resolve_url

DEAD_PG = "postgresql+psycopg://postgres:s3cret@127.0.0.1:1/test"


def test_a_dead_server_is_reported_quickly_without_the_password() -> None:
    started = time.monotonic()
    with pytest.raises(DatabaseUnavailableError) as caught:
        open_database(DEAD_PG, connect_timeout=2)
    assert time.monotonic() - started < 5
    message = str(caught.value)
    assert message.startswith("database postgresql+psycopg://postgres:***@127.0.0.1:1/test ")
    assert "s3cret" not in message
    assert "\n" not in message


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("not a url", r"not a database URL: 'not a url'"),
        ("mysql://root@localhost/x", r"unsupported database mysql://root@localhost/x"),
        ("sqlite:////no/such/dir/x.sqlite", r"directory /no/such/dir does not exist"),
    ],
    ids=["garbage", "a backend bbv does not support", "a SQLite file in a missing directory"],
)
def test_urls_that_cannot_work_say_why(url: str, message: str) -> None:
    with pytest.raises(StoreError, match=message):
        open_database(url)


def test_the_url_comes_from_the_flag_then_the_environment_then_the_data_directory(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    monkeypatch.delenv("BBV_DB", raising=False)
    assert resolve_url() == f"sqlite:///{tmp_path / 'bbv-scheduler' / 'bbv.sqlite'}"
    assert resolve_url() == default_url()
    assert (tmp_path / "bbv-scheduler").is_dir()
    monkeypatch.setenv("BBV_DB", "sqlite:///from-env.sqlite")
    assert resolve_url() == "sqlite:///from-env.sqlite"
    assert resolve_url("sqlite:///flag.sqlite") == "sqlite:///flag.sqlite"


def _hold_lock(db_url: str, db: Database) -> Any:
    """Another writer that holds the write lock (SQLite) or the row (PostgreSQL)."""
    if db.backend == "sqlite":
        holder = sqlite3.connect(db_url.removeprefix("sqlite:///"), isolation_level=None)
        holder.execute("BEGIN IMMEDIATE")
        return holder
    connection = db.engine.connect()
    connection.execute(text("SELECT id FROM definitions FOR UPDATE"))
    return connection


@pytest.mark.slow
def test_a_locked_database_fails_in_bounded_time_and_writes_nothing(
    db_url: str, db: Database
) -> None:
    TourRepository(db, validator=None, next_runs=None).apply(
        [tour("night", "gate")], changed_by="a"
    )
    holder = _hold_lock(db_url, db)
    impatient = open_database(db_url, busy_timeout=0.3)
    repo = TourRepository(impatient, validator=None, next_runs=None)
    started = time.monotonic()
    try:
        with pytest.raises(DatabaseUnavailableError, match="is locked by another writer"):
            repo.apply([tour("night", "gate", dwell="1s"), tour("new", "quay")], changed_by="b")
        assert time.monotonic() - started < 3
    finally:
        holder.rollback()
        holder.close()
        impatient.close()
    listed = TourRepository(db, validator=None, next_runs=None).definitions()
    assert [(d.name, d.revision) for d in listed] == [("night", 1)]


@pytest.mark.parametrize(
    ("writable", "reason", "hint"),
    [
        (False, "unable to open database file", True),
        (False, "attempt to write a readonly database", True),
        (True, "unable to open database file", False),
        (False, "disk I/O error", False),
    ],
    ids=["cannot open, directory read-only", "read-only", "directory writable", "other"],
)
def test_a_sqlite_file_that_cannot_be_opened_says_whether_its_directory_is_writable(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, writable: bool, reason: str, hint: bool
) -> None:
    # Root writes through file modes, so the directory's verdict is stood in for.
    asked: list[tuple[str, int]] = []

    def access(path: str, mode: int) -> bool:
        asked.append((str(path), mode))
        return writable

    monkeypatch.setattr("scheduler.store.db.os.access", access)
    with Database(f"sqlite:///{tmp_path / 'bbv.sqlite'}") as db:
        message = str(db.unavailable(sqlite3.OperationalError(reason)))
    expected = f"database sqlite:///{tmp_path / 'bbv.sqlite'} is unavailable: {reason}"
    if hint:
        expected += (
            f" (directory {tmp_path} is not writable; SQLite needs to write beside the file)"
        )
    assert message == expected
    assert asked == ([(str(tmp_path), os.W_OK)] if "open" in reason or "readonly" in reason else [])
