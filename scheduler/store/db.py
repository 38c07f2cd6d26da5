"""Engines, connections and transactions from a database URL; where the migrations live.

The URL comes from ``--db``, else the ``BBV_DB`` environment variable, else a SQLite
file in the user's data directory. SQLite connections run in WAL mode with foreign
keys on and a busy timeout; write transactions start with ``BEGIN IMMEDIATE`` so two
writers queue for the lock instead of failing half-way (a deferred transaction that
read first cannot upgrade to a writer once another has committed). PostgreSQL goes
through psycopg 3 with a connect timeout and a lock timeout, so a dead or blocked
server becomes a :class:`DatabaseUnavailableError` within seconds, never a hang.

Every driver error leaves this module as a :class:`StoreError` naming the URL (with
the password hidden); the session is rolled back first, so nothing is half-written.

Alembic is configured here in code (there is no ``alembic.ini``): :func:`alembic_config`
points it at :func:`migrations_dir`.
"""

from __future__ import annotations

import os
import sysconfig
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import platformdirs
from sqlalchemy import Connection, Engine, create_engine, event, exc
from sqlalchemy.engine import URL, make_url
from sqlalchemy.orm import Session

from scheduler.errors import DatabaseUnavailableError, StoreError

if TYPE_CHECKING:
    from alembic.config import Config

ENV_VAR = "BBV_DB"
APP_NAME = "bbv-scheduler"
DEFAULT_FILE = "bbv.sqlite"
# Where a wheel installs the migrations (pyproject's data-files).
SHARE_DIR = ("share", APP_NAME, "migrations")
_WRITE = "bbv_write"
_PG_LOCK_MESSAGES = ("lock timeout", "could not obtain lock", "deadlock detected")
_SQLITE_LOCK_MESSAGES = ("database is locked", "database table is locked")


def default_url(*, create: bool = True) -> str:
    """The SQLite file in the user's data directory (made, with ``create``)."""
    directory = Path(platformdirs.user_data_dir(APP_NAME))
    if create:
        directory.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{directory / DEFAULT_FILE}"


def resolve_url(url: str | None = None, *, create: bool = True) -> str:
    """``url`` if given, else ``$BBV_DB``, else :func:`default_url`."""
    return url or os.environ.get(ENV_VAR) or default_url(create=create)


def sqlite_file(url: str) -> Path | None:
    """The file of a SQLite URL (None: another backend, or in memory)."""
    try:
        parsed = make_url(url)
    except exc.ArgumentError:
        return None
    path = parsed.database
    if not parsed.drivername.startswith("sqlite") or not path or path == ":memory:":
        return None
    if path.startswith("file:"):
        return None
    return Path(path).expanduser()


def redact(url: str | URL) -> str:
    """The URL as it may be printed: the password replaced by ``***``."""
    try:
        return make_url(url).render_as_string(hide_password=True)
    except exc.ArgumentError:
        return "<unparsable URL>"


def first_line(err: BaseException) -> str:
    """The driver's message without its hints, cursor dumps and SQL."""
    cause = getattr(err, "orig", None) or err
    lines = [line.strip() for line in str(cause).strip().splitlines() if line.strip()]
    return lines[0] if lines else type(cause).__name__


class Database:
    """One database: an engine with its pool, and transactions that map errors."""

    def __init__(
        self, url: str, *, busy_timeout: float = 5.0, connect_timeout: float = 5.0
    ) -> None:
        try:
            parsed = make_url(url)
        except exc.ArgumentError as err:
            raise StoreError(
                f"not a database URL: {url!r} (use sqlite:///PATH or "
                "postgresql+psycopg://USER@HOST:PORT/DB)"
            ) from err
        self.backend = parsed.get_backend_name()
        self.busy_timeout = busy_timeout
        if self.backend == "sqlite":
            self.engine = _sqlite_engine(parsed, busy_timeout)
        elif self.backend == "postgresql":
            if parsed.drivername == "postgresql":
                # psycopg 3 is the driver this project ships with; psycopg2 is not installed.
                parsed = parsed.set(drivername="postgresql+psycopg")
            self.engine = _postgresql_engine(parsed, busy_timeout, connect_timeout)
        else:
            raise StoreError(
                f"unsupported database {redact(parsed)}: use sqlite:///PATH or "
                "postgresql+psycopg://USER@HOST:PORT/DB"
            )
        self.url = parsed
        self.display_url = redact(parsed)
        self._write_engine = self.engine.execution_options(**{_WRITE: True})

    def __enter__(self) -> Database:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Close every pooled connection."""
        self.engine.dispose()

    @contextmanager
    def transaction(self, *, write: bool = False) -> Iterator[Session]:
        """A session in one transaction: committed on success, rolled back on any error.

        ``write=True`` takes SQLite's write lock up front (``BEGIN IMMEDIATE``), so the
        transaction reads what it is about to change under the lock.
        """
        engine = self._write_engine if write else self.engine
        with (
            self.translate_errors(),
            Session(engine, expire_on_commit=False) as session,
            session.begin(),
        ):
            yield session

    @contextmanager
    def connect(self, *, write: bool = False) -> Iterator[Connection]:
        """A bare connection (for migrations); errors mapped like :meth:`transaction`."""
        engine = self._write_engine if write else self.engine
        with self.translate_errors(), engine.connect() as connection:
            yield connection

    @contextmanager
    def translate_errors(self) -> Iterator[None]:
        """Turn driver errors into one-line :class:`StoreError` s naming this database."""
        try:
            yield
        except (exc.OperationalError, exc.InterfaceError) as err:
            raise self.unavailable(err) from err
        except exc.SQLAlchemyError as err:
            raise StoreError(f"database {self.display_url}: {first_line(err)}") from err

    def unavailable(self, err: BaseException) -> DatabaseUnavailableError:
        reason = first_line(err)
        lowered = reason.lower()
        if any(text in lowered for text in (*_SQLITE_LOCK_MESSAGES, *_PG_LOCK_MESSAGES)):
            return DatabaseUnavailableError(
                f"database {self.display_url} is locked by another writer "
                f"(waited {self.busy_timeout:g} s): {reason}"
            )
        hint = self._sqlite_hint(lowered)
        return DatabaseUnavailableError(
            f"database {self.display_url} is unavailable: {reason}{hint}"
        )

    def _sqlite_hint(self, lowered: str) -> str:
        """Why SQLite could not open or write its file, where the directory says."""
        path = self.url.database if self.backend == "sqlite" else None
        if not path or path == ":memory:" or path.startswith("file:"):
            return ""
        if "unable to open" not in lowered and "readonly" not in lowered:
            return ""
        directory = Path(path).expanduser().resolve().parent
        if not os.access(directory, os.W_OK):
            # WAL mode creates -wal and -shm files beside the database, even to read it.
            return (
                f" (directory {directory} is not writable; SQLite needs to write beside the file)"
            )
        return ""


def _sqlite_engine(url: URL, busy_timeout: float) -> Engine:
    path = url.database
    if path and path != ":memory:" and not path.startswith("file:"):
        parent = Path(path).expanduser().resolve().parent
        if not parent.is_dir():
            raise DatabaseUnavailableError(
                f"database {redact(url)} is unavailable: directory {parent} does not exist"
            )
    engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": busy_timeout})

    @event.listens_for(engine, "connect")
    def _configure(dbapi_connection: Any, _record: Any) -> None:
        # Take transaction control away from the sqlite3 module, so BEGIN is ours.
        dbapi_connection.isolation_level = None
        dbapi_connection.execute(f"PRAGMA busy_timeout = {int(busy_timeout * 1000)}")
        dbapi_connection.execute("PRAGMA foreign_keys = ON")
        dbapi_connection.execute("PRAGMA journal_mode = WAL")
        # A relay ON is journaled before its frame is sent; it must survive power loss
        # too, not only a killed process, and commits here are a few per minute.
        dbapi_connection.execute("PRAGMA synchronous = FULL")

    @event.listens_for(engine, "begin")
    def _begin(connection: Connection) -> None:
        immediate = connection.get_execution_options().get(_WRITE, False)
        connection.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

    return engine


def _postgresql_engine(url: URL, lock_timeout: float, connect_timeout: float) -> Engine:
    engine = create_engine(
        url,
        pool_pre_ping=True,
        # libpq accepts whole seconds and treats anything under 2 as 2.
        connect_args={"connect_timeout": max(2, round(connect_timeout))},
    )

    @event.listens_for(engine, "connect")
    def _configure(dbapi_connection: Any, _record: Any) -> None:
        with dbapi_connection.cursor() as cursor:
            cursor.execute(f"SET lock_timeout = {int(lock_timeout * 1000)}")
        dbapi_connection.commit()

    return engine


def migrations_dir() -> Path:
    """The Alembic script directory, for a source checkout or an installed wheel.

    A source checkout (the editable install) is recognised by ``pyproject.toml`` next to
    the package, so a stale copy installed as data never shadows the migrations being
    edited. A wheel carries them as data files under ``<prefix>/share/bbv-scheduler``.
    """
    root = Path(__file__).resolve().parents[2]
    candidates = [root / "migrations"] if (root / "pyproject.toml").is_file() else []
    for scheme in (sysconfig.get_default_scheme(), sysconfig.get_preferred_scheme("user")):
        candidates.append(Path(sysconfig.get_path("data", scheme)).joinpath(*SHARE_DIR))
    for candidate in candidates:
        if (candidate / "env.py").is_file():
            return candidate
    searched = ", ".join(str(path) for path in candidates)
    raise StoreError(f"cannot find the database migrations (looked in {searched}); reinstall")


def alembic_config(connection: Connection | None = None) -> Config:
    """Alembic configured in code; ``connection`` is the one the migrations run on."""
    from alembic.config import Config

    config = Config()
    # ConfigParser interpolates '%', which a path may contain.
    config.set_main_option("script_location", str(migrations_dir()).replace("%", "%%"))
    config.set_main_option("path_separator", "os")
    if connection is not None:
        config.attributes["connection"] = connection
    return config
