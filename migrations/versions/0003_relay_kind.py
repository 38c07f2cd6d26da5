"""Relay schedules are definitions of kind ``relay`` (they were ``job`` with type relay).

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16
"""

from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None

_TABLES = ("definitions", "definition_revisions", "runs")
_OLD = "kind IN ('site', 'tour', 'job')"
_NEW = "kind IN ('site', 'tour', 'job', 'relay')"


def _relay_names(connection: sa.Connection) -> set[str]:
    """Names of the stored job definitions that are relay schedules."""
    rows = connection.execute(
        sa.text("SELECT name, document FROM definition_revisions WHERE kind = 'job'")
    )
    names = set()
    for name, document in rows:
        doc = json.loads(document) if isinstance(document, str) else document
        if isinstance(doc, dict) and doc.get("type") == "relay":
            names.add(name)
    return names


def _set_constraint(check: str) -> None:
    for table in _TABLES:
        # Batch mode: SQLite rebuilds the table to change a CHECK; PostgreSQL alters it.
        with op.batch_alter_table(table) as batch:
            batch.drop_constraint(op.f(f"ck_{table}_kind"), type_="check")
            batch.create_check_constraint("kind", check)


def upgrade() -> None:
    _set_constraint(_NEW)
    connection = op.get_bind()
    names = _relay_names(connection)
    for table in _TABLES:
        for name in sorted(names):
            connection.execute(
                sa.text(f"UPDATE {table} SET kind = 'relay' WHERE kind = 'job' AND name = :n"),
                {"n": name},
            )


def downgrade() -> None:
    connection = op.get_bind()
    for table in _TABLES:
        connection.execute(sa.text(f"UPDATE {table} SET kind = 'job' WHERE kind = 'relay'"))
    _set_constraint(_OLD)
