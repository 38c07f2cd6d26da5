"""Alarms are definitions of kind ``alarm``: the kind checks take it.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

_TABLES = ("definitions", "definition_revisions", "runs")
_OLD = "kind IN ('site', 'tour', 'job', 'relay')"
_NEW = "kind IN ('site', 'tour', 'job', 'relay', 'alarm')"


def _set_constraint(check: str) -> None:
    for table in _TABLES:
        # Batch mode: SQLite rebuilds the table to change a CHECK; PostgreSQL alters it.
        with op.batch_alter_table(table) as batch:
            batch.drop_constraint(op.f(f"ck_{table}_kind"), type_="check")
            batch.create_check_constraint("kind", check)


def upgrade() -> None:
    _set_constraint(_NEW)


def downgrade() -> None:
    # An older engine cannot read an alarm: its rows go with the kind (the files that
    # declared them still hold them, to apply again after an upgrade).
    connection = op.get_bind()
    for table in reversed(_TABLES):
        connection.execute(sa.text(f"DELETE FROM {table} WHERE kind = 'alarm'"))
    _set_constraint(_OLD)
