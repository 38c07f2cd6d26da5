"""Initial schema: definitions and their history, the site tree, the engine's journals.

Revision ID: 0001
Revises:
Create Date: 2026-01-01
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")
WHEN = sa.DateTime(timezone=True)
KINDS = "kind IN ('site', 'tour', 'job')"


def upgrade() -> None:
    op.create_table(
        "definitions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(length=8), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("document", JSON, nullable=False),
        sa.Column("cameras", JSON, nullable=False),
        sa.Column("schedule", sa.Text(), nullable=False),
        sa.Column("enabled", sa.Boolean(), nullable=False),
        sa.Column("revision", sa.Integer(), nullable=False),
        sa.Column("changed_by", sa.String(length=200), nullable=False),
        sa.Column("changed_at", WHEN, nullable=False),
        sa.CheckConstraint(KINDS, name=op.f("ck_definitions_kind")),
        sa.CheckConstraint("revision >= 1", name=op.f("ck_definitions_revision")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_definitions")),
        sa.UniqueConstraint("kind", "name", name=op.f("uq_definitions_kind_name")),
    )
    op.create_table(
        "definition_revisions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(length=8), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("revision", sa.Integer(), nullable=False),
        sa.Column("action", sa.String(length=16), nullable=False),
        sa.Column("document", JSON, nullable=False),
        sa.Column("cameras", JSON, nullable=False),
        sa.Column("schedule", sa.Text(), nullable=False),
        sa.Column("enabled", sa.Boolean(), nullable=False),
        sa.Column("changed_by", sa.String(length=200), nullable=False),
        sa.Column("changed_at", WHEN, nullable=False),
        sa.Column("note", sa.Text(), nullable=True),
        sa.CheckConstraint(
            "action IN ('create', 'change', 'enable', 'disable', 'delete', 'rollback')",
            name=op.f("ck_definition_revisions_action"),
        ),
        sa.CheckConstraint(KINDS, name=op.f("ck_definition_revisions_kind")),
        sa.CheckConstraint("revision >= 1", name=op.f("ck_definition_revisions_revision")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_definition_revisions")),
        sa.UniqueConstraint(
            "kind", "name", "revision", name=op.f("uq_definition_revisions_kind_name_revision")
        ),
    )
    op.create_table(
        "sites",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("definition_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("timezone", sa.String(length=64), nullable=True),
        sa.Column("latitude", sa.Float(), nullable=True),
        sa.Column("longitude", sa.Float(), nullable=True),
        sa.ForeignKeyConstraint(
            ["definition_id"],
            ["definitions.id"],
            name=op.f("fk_sites_definition_id_definitions"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_sites")),
        sa.UniqueConstraint("definition_id", name=op.f("uq_sites_definition_id")),
        sa.UniqueConstraint("name", name=op.f("uq_sites_name")),
    )
    op.create_table(
        "buses",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("site_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("port", sa.String(length=500), nullable=True),
        sa.Column("document", JSON, nullable=False),
        sa.ForeignKeyConstraint(
            ["site_id"], ["sites.id"], name=op.f("fk_buses_site_id_sites"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_buses")),
        sa.UniqueConstraint("site_id", "name", name=op.f("uq_buses_site_id_name")),
    )
    op.create_table(
        "cameras",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("site_id", sa.Integer(), nullable=False),
        sa.Column("bus_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("address", sa.Integer(), nullable=False),
        sa.Column("document", JSON, nullable=False),
        sa.CheckConstraint("address BETWEEN 1 AND 96", name=op.f("ck_cameras_address")),
        sa.ForeignKeyConstraint(
            ["bus_id"], ["buses.id"], name=op.f("fk_cameras_bus_id_buses"), ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["site_id"], ["sites.id"], name=op.f("fk_cameras_site_id_sites"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_cameras")),
        sa.UniqueConstraint("bus_id", "address", name=op.f("uq_cameras_bus_id_address")),
        sa.UniqueConstraint("site_id", "name", name=op.f("uq_cameras_site_id_name")),
    )
    op.create_table(
        "runs",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(length=8), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("revision", sa.Integer(), nullable=True),
        sa.Column("camera", sa.String(length=200), nullable=False),
        sa.Column("bus", sa.String(length=200), nullable=True),
        sa.Column("address", sa.Integer(), nullable=True),
        sa.Column("engine", sa.String(length=200), nullable=True),
        sa.Column("started_at", WHEN, nullable=False),
        sa.Column("ended_at", WHEN, nullable=True),
        sa.Column("outcome", sa.String(length=16), nullable=True),
        sa.Column("detail", sa.Text(), nullable=True),
        sa.CheckConstraint(KINDS, name=op.f("ck_runs_kind")),
        sa.CheckConstraint(
            "outcome IN ('completed', 'preempted', 'stopped', 'failed', 'interrupted', 'skipped')",
            name=op.f("ck_runs_outcome"),
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_runs")),
    )
    op.create_index("ix_runs_name_started_at", "runs", ["name", "started_at"])
    op.create_index("ix_runs_camera_started_at", "runs", ["camera", "started_at"])
    op.create_index(op.f("ix_runs_ended_at"), "runs", ["ended_at"])
    op.create_table(
        "audit_log",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("at", WHEN, nullable=False),
        sa.Column("actor", sa.String(length=200), nullable=False),
        sa.Column("source", sa.String(length=16), nullable=False),
        sa.Column("action", sa.String(length=200), nullable=False),
        sa.Column("camera", sa.String(length=200), nullable=True),
        sa.Column("detail", JSON, nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_audit_log")),
    )
    op.create_index(op.f("ix_audit_log_at"), "audit_log", ["at"])
    op.create_table(
        "relay_journal",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("bus", sa.String(length=200), nullable=False),
        sa.Column("address", sa.Integer(), nullable=False),
        sa.Column("aux", sa.Integer(), nullable=False),
        sa.Column("camera", sa.String(length=200), nullable=True),
        sa.Column("tag", sa.String(length=200), nullable=False),
        sa.Column("on_since", WHEN, nullable=False),
        sa.Column("expected_off_by", WHEN, nullable=True),
        sa.Column("off_at", WHEN, nullable=True),
        sa.Column("off_reason", sa.String(length=200), nullable=True),
        sa.CheckConstraint("address BETWEEN 1 AND 96", name=op.f("ck_relay_journal_address")),
        sa.CheckConstraint("aux BETWEEN 1 AND 8", name=op.f("ck_relay_journal_aux")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_relay_journal")),
    )
    op.create_index("ix_relay_journal_bus_off_at", "relay_journal", ["bus", "off_at"])
    op.create_table(
        "engine_leases",
        sa.Column("bus", sa.String(length=200), nullable=False),
        sa.Column("holder", sa.String(length=200), nullable=False),
        sa.Column("acquired_at", WHEN, nullable=False),
        sa.Column("heartbeat_at", WHEN, nullable=False),
        sa.Column("expires_at", WHEN, nullable=False),
        sa.PrimaryKeyConstraint("bus", name=op.f("pk_engine_leases")),
    )


def downgrade() -> None:
    op.drop_table("engine_leases")
    op.drop_index("ix_relay_journal_bus_off_at", table_name="relay_journal")
    op.drop_table("relay_journal")
    op.drop_index(op.f("ix_audit_log_at"), table_name="audit_log")
    op.drop_table("audit_log")
    op.drop_index(op.f("ix_runs_ended_at"), table_name="runs")
    op.drop_index("ix_runs_camera_started_at", table_name="runs")
    op.drop_index("ix_runs_name_started_at", table_name="runs")
    op.drop_table("runs")
    op.drop_table("cameras")
    op.drop_table("buses")
    op.drop_table("sites")
    op.drop_table("definition_revisions")
    op.drop_table("definitions")
