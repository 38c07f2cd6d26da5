"""The schema version of a database: where it stands, moving it, and opening it safely.

:func:`open_database` is what the CLI and the engine call: it creates the schema in an
empty database, accepts one at the code's head, and refuses one it cannot serve with a
line that says what to do. A database *behind* the code is not upgraded silently (with
PostgreSQL, engines on other hosts may still run the older code against it); a
database *ahead* of the code (:class:`SchemaTooNewError`) would be misread.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from sqlalchemy import inspect, text

from scheduler import __version__
from scheduler.errors import NoDatabaseError, SchemaTooNewError, SchemaTooOldError, StoreError
from scheduler.store.db import Database, alembic_config, redact, resolve_url, sqlite_file

if TYPE_CHECKING:
    from alembic.script import ScriptDirectory

# The newest migration in migrations/versions (a test holds it to Alembic's own head).
# A database already at it is opened without importing Alembic, which costs a fifth of
# a second: the engine's start, and its first relay OFF after a crash, wait for it.
HEAD_REVISION = "0005"


@dataclass(frozen=True)
class SchemaState:
    """Where a database stands against the migrations this code ships."""

    url: str
    current: str | None
    head: str
    known: bool

    @property
    def status(self) -> str:
        if self.current is None:
            return "empty"
        if not self.known:
            return "newer than this bbv"
        return "up to date" if self.current == self.head else "behind"


def scripts() -> ScriptDirectory:
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(alembic_config())


def head_revision() -> str:
    head = scripts().get_current_head()
    if head is None:
        raise StoreError("the migrations directory holds no revisions; reinstall")
    return head


def current_revision(db: Database) -> str | None:
    """The revision stamped in the database, or None for an empty one."""
    from alembic.runtime.migration import MigrationContext

    with db.connect() as connection:
        current = MigrationContext.configure(connection).get_current_revision()
        connection.rollback()
    return current


def _stamped_revisions(db: Database) -> list[str]:
    """The revisions in Alembic's version table, read with plain SQL (none if empty)."""
    with db.connect() as connection:
        rows: list[str] = []
        if inspect(connection).has_table("alembic_version"):
            rows = list(connection.scalars(text("SELECT version_num FROM alembic_version")))
        connection.rollback()
    return rows


def state(db: Database) -> SchemaState:
    current = current_revision(db)
    known = current is None or _is_known(current)
    return SchemaState(db.display_url, current, head_revision(), known)


def upgrade(db: Database, target: str = "head") -> tuple[str | None, str | None]:
    """Migrate up to ``target``; returns (before, after)."""
    from alembic import command

    before = _refuse_unknown(db)
    _check_target(target, "head", "+1 (one up) or head (the newest)")
    _run(db, command.upgrade, target)
    return before, current_revision(db)


def downgrade(db: Database, target: str) -> tuple[str | None, str | None]:
    """Migrate down to ``target`` (a revision, ``-1`` or ``base``); returns (before, after)."""
    from alembic import command

    before = _refuse_unknown(db)
    if before is None:
        raise StoreError(f"database {db.display_url} is empty; nothing to downgrade")
    _check_target(target, "base", "-1 (one down) or base (empty)")
    _run(db, command.downgrade, target)
    return before, current_revision(db)


def ensure_schema(db: Database) -> SchemaState:
    """Create the schema in an empty database; refuse one that is behind or ahead."""
    if _stamped_revisions(db) == [HEAD_REVISION]:
        return SchemaState(db.display_url, HEAD_REVISION, HEAD_REVISION, known=True)
    found = state(db)
    if found.status == "empty":
        upgrade(db)
        return state(db)
    if found.status == "newer than this bbv":
        raise _too_new(db, found.current or "", found.head)
    if found.status == "behind":
        raise SchemaTooOldError(
            f"database {db.display_url} has schema revision {found.current}; this bbv "
            f"needs {found.head}: run `bbv db upgrade --db URL` once all engines are updated"
        )
    return found


def open_database(
    url: str | None = None,
    *,
    busy_timeout: float = 5.0,
    connect_timeout: float = 5.0,
    create: bool = True,
) -> Database:
    """A :class:`Database` for ``url`` (or the default), with its schema ready to use.

    ``create=False`` is for commands that only read: they never make a database, nor
    its file or directory, nor its schema; a URL with nothing behind it (a typo, the
    default database of a user who never applied a site) is :class:`NoDatabaseError`.
    """
    resolved = resolve_url(url, create=create)
    if not create:
        path = sqlite_file(resolved)
        if path is not None and not path.is_file():
            raise _no_database(resolved, "there is no such file")
    db = Database(resolved, busy_timeout=busy_timeout, connect_timeout=connect_timeout)
    try:
        if not create and state(db).status == "empty":
            raise _no_database(db.display_url, "it holds no bbv tables")
        ensure_schema(db)
    except BaseException:
        db.close()
        raise
    return db


def _no_database(url: str, why: str) -> NoDatabaseError:
    return NoDatabaseError(
        f"no bbv database at {redact(url)} ({why}): check --db or $BBV_DB, or store a "
        "site there first with `bbv tour apply DIR`"
    )


def _is_known(revision: str) -> bool:
    from alembic.util import CommandError

    try:
        return scripts().get_revision(revision) is not None
    except CommandError:
        return False


def _check_target(target: str, word: str, others: str) -> None:
    """A StoreError for a target that is neither ``word``, relative, nor a revision."""
    if target == word or target.startswith(("+", "-")) or _is_known(target):
        return
    known = ", ".join(r.revision for r in reversed(list(scripts().walk_revisions())))
    raise StoreError(
        f"no schema revision {target!r}: this bbv knows {known}; give one of them, {others}"
    )


def _refuse_unknown(db: Database) -> str | None:
    current = current_revision(db)
    if current is not None and not _is_known(current):
        raise _too_new(db, current, head_revision())
    return current


def _too_new(db: Database, current: str, head: str) -> SchemaTooNewError:
    return SchemaTooNewError(
        f"database {db.display_url} has schema revision {current}, newer than this bbv "
        f"{__version__} knows (its newest is {head}); upgrade bbv-scheduler"
    )


def _run(db: Database, operation: Any, target: str) -> None:
    from alembic.util import CommandError

    with db.connect(write=True) as connection:
        sqlite = db.backend == "sqlite"
        if sqlite:
            # SQLite's own recipe for schema changes: foreign keys off outside the
            # transaction, so rebuilding a parent table cannot cascade into its children.
            connection.connection.driver_connection.execute("PRAGMA foreign_keys = OFF")  # type: ignore[union-attr]
        try:
            operation(alembic_config(connection), target)
        except CommandError as err:
            if str(err).startswith("Relative revision"):
                raise StoreError(
                    f"database {db.display_url}: cannot move {target} revisions from where "
                    "it stands (`bbv db current` shows it)"
                ) from err
            raise StoreError(f"database {db.display_url}: {err}") from err
        finally:
            if sqlite:
                connection.connection.driver_connection.execute("PRAGMA foreign_keys = ON")  # type: ignore[union-attr]
