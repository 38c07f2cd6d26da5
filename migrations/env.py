"""Alembic environment of bbv-scheduler.

Alembic is driven from code (``scheduler.store.schema``), never from an ini file: the
caller hands over the connection in ``config.attributes["connection"]``. The whole
upgrade runs in one transaction on both backends (SQLite has transactional DDL once
the driver leaves BEGIN to us), under a lock, so two processes that find an empty
database at once create the schema once.
"""

from __future__ import annotations

from typing import Any, Literal

from alembic import context
from alembic.autogenerate.api import AutogenContext
from alembic.runtime.environment import NameFilterParentNames, NameFilterType
from sqlalchemy import Connection, text

from scheduler.store.columns import UTCDateTime
from scheduler.store.models import Base

# Any fixed 64-bit number; it only has to differ from other advisory locks in the database.
MIGRATION_LOCK = 0x6262_765F_6D69_6772


def include_name(name: str | None, type_: NameFilterType, _parents: NameFilterParentNames) -> bool:
    # A job store kept in the same database (APScheduler's) is not ours to migrate.
    return not (type_ == "table" and name is not None and name.startswith("apscheduler"))


def render_item(type_: str, obj: Any, autogen_context: AutogenContext) -> str | Literal[False]:
    # Migrations are frozen history: spell column types in plain SQLAlchemy, so a later
    # change to scheduler.store.columns cannot change what an old migration creates.
    if type_ == "type" and isinstance(obj, UTCDateTime):
        return "sa.DateTime(timezone=True)"
    return False


def configure(connection: Connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=Base.metadata,
        include_name=include_name,
        render_item=render_item,
        transactional_ddl=True,
        render_as_batch=True,
        compare_type=True,
    )


def run_online(connection: Connection) -> None:
    configure(connection)
    with context.begin_transaction():
        if connection.dialect.name == "postgresql":
            connection.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": MIGRATION_LOCK})
        context.run_migrations()
        if connection.dialect.name == "sqlite":
            # Foreign keys are off while tables are rebuilt; refuse to commit a broken link.
            broken = connection.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
            if broken:
                raise RuntimeError(f"migration left broken foreign keys: {broken[:3]}")


def run_offline() -> None:
    context.configure(
        url=context.config.get_main_option("sqlalchemy.url"),
        target_metadata=Base.metadata,
        literal_binds=True,
        transactional_ddl=True,
        render_item=render_item,
    )
    with context.begin_transaction():
        context.run_migrations()


if context.is_offline_mode():
    run_offline()
else:
    given = context.config.attributes.get("connection")
    if given is None:
        raise RuntimeError("run migrations with `bbv db upgrade`, not the alembic command")
    run_online(given)
