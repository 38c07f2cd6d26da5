"""The line each bus was last driven on, for the relay OFFs a new process sends first.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-16
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "bus_lines",
        sa.Column("bus", sa.String(length=200), nullable=False),
        sa.Column("port", sa.String(length=500), nullable=False),
        sa.Column("baud", sa.Integer(), nullable=False),
        sa.Column("format", sa.String(length=8), nullable=False),
        sa.Column("gap_s", sa.Float(), nullable=False),
        sa.Column("address_gap_s", sa.Float(), nullable=False),
        sa.Column("engine", sa.String(length=200), nullable=False),
        sa.Column("since", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("bus", name=op.f("pk_bus_lines")),
    )


def downgrade() -> None:
    op.drop_table("bus_lines")
