"""The relay journal and ``bus_lines`` are keyed by site and line, not by the bus's name;
runs name their site.

One database may hold several sites, each with a bus called ``main`` on a line of its
own: keyed by the name alone, one site's engine read the other's open relays and
switched them OFF on its own line. Each journal entry now names its site and its line
(:func:`scheduler.bus.lease.line_key`, the spelling the line's lease is keyed by, but
symlinks as the site names them: see ``scheduler.bus.place``), and
``bus_lines`` holds one row per site and line, with the host of the engine that noted
it (the early OFFs of a new process are this host's lines only). A run names its site
too: an engine closes its own site's runs left open by a crash, not another's on a bus
of the same name, and a job of another site with the same name is not its run.

Existing rows are filled from what is known: the line from the port ``bus_lines``
noted for the entry's bus, the site (of entries, lines and runs) from the ``sites``
table when it holds exactly one site (a database whose engines ran their sites from files does not know them), the
host from the engine id (``host:pid``). What is not known is ``''``: an entry of
unknown site is switched off by the engine of any site on its line, one of unknown
line by the engine of the bus of its name (as every entry was before); a run of
unknown site is of any site.

Downgrade keeps one ``bus_lines`` row per bus name (the newest) and drops the columns.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from scheduler.bus.lease import line_key

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

_NAME = 200
_PORT = 500
_LINE_COLUMNS = ("port", "baud", "format", "gap_s", "address_gap_s", "engine", "since")


def _bus_lines_table(*, keyed_by_line: bool) -> sa.Table:
    """``bus_lines`` as revision 0004 (``keyed_by_line``) or 0002-0003 has it."""
    columns: list[sa.Column[object]] = []
    if keyed_by_line:
        columns += [
            sa.Column("site", sa.String(length=_NAME), nullable=False),
            sa.Column("line", sa.String(length=_PORT), nullable=False),
        ]
    columns += [
        sa.Column("bus", sa.String(length=_NAME), nullable=False),
        sa.Column("port", sa.String(length=_PORT), nullable=False),
        sa.Column("baud", sa.Integer(), nullable=False),
        sa.Column("format", sa.String(length=8), nullable=False),
        sa.Column("gap_s", sa.Float(), nullable=False),
        sa.Column("address_gap_s", sa.Float(), nullable=False),
        sa.Column("engine", sa.String(length=_NAME), nullable=False),
    ]
    if keyed_by_line:
        columns.append(sa.Column("host", sa.String(length=_NAME), nullable=False))
    columns.append(sa.Column("since", sa.DateTime(timezone=True), nullable=False))
    key = ("site", "line") if keyed_by_line else ("bus",)
    return sa.Table(
        "bus_lines",
        sa.MetaData(),
        *columns,
        sa.PrimaryKeyConstraint(*key, name="pk_bus_lines"),
    )


def _the_site(connection: sa.Connection) -> str:
    """The one site the database stores, or ``''`` (none, or several)."""
    names = [row[0] for row in connection.execute(sa.text("SELECT name FROM sites"))]
    return names[0] if len(names) == 1 else ""


def upgrade() -> None:
    connection = op.get_bind()
    site = _the_site(connection)
    old = _bus_lines_table(keyed_by_line=False)
    rows = [dict(row._mapping) for row in connection.execute(sa.select(old))]
    line_of = {row["bus"]: line_key(row["port"], resolve=False) for row in rows}

    with op.batch_alter_table("relay_journal") as batch:
        batch.add_column(sa.Column("site", sa.String(length=_NAME), nullable=True))
        batch.add_column(sa.Column("line", sa.String(length=_PORT), nullable=True))
    journal = sa.table(
        "relay_journal", sa.column("bus"), sa.column("site"), sa.column("line")
    )
    connection.execute(sa.update(journal).values(site=site, line=""))
    for bus, line in sorted(line_of.items()):
        connection.execute(sa.update(journal).where(journal.c.bus == bus).values(line=line))
    with op.batch_alter_table("relay_journal") as batch:
        batch.alter_column("site", existing_type=sa.String(length=_NAME), nullable=False)
        batch.alter_column("line", existing_type=sa.String(length=_PORT), nullable=False)
        batch.drop_index("ix_relay_journal_bus_off_at")
        batch.create_index("ix_relay_journal_line_off_at", ["line", "off_at"])

    with op.batch_alter_table("runs") as batch:
        batch.add_column(sa.Column("site", sa.String(length=_NAME), nullable=True))
    connection.execute(sa.update(sa.table("runs", sa.column("site"))).values(site=site))
    with op.batch_alter_table("runs") as batch:
        batch.alter_column("site", existing_type=sa.String(length=_NAME), nullable=False)

    # One row per site and line: of two buses noted on one line, the newest stands.
    kept: dict[str, dict[str, object]] = {}
    for row in sorted(rows, key=lambda r: r["since"]):
        host = str(row["engine"]).rpartition(":")[0] or str(row["engine"])
        kept[line_of[row["bus"]]] = {**row, "site": site, "line": line_of[row["bus"]], "host": host}
    op.drop_table("bus_lines")
    new = _bus_lines_table(keyed_by_line=True)
    new.create(connection)
    if kept:
        connection.execute(sa.insert(new), list(kept.values()))


def downgrade() -> None:
    connection = op.get_bind()
    new = _bus_lines_table(keyed_by_line=True)
    rows = [dict(row._mapping) for row in connection.execute(sa.select(new))]
    kept: dict[str, dict[str, object]] = {}
    for row in sorted(rows, key=lambda r: r["since"]):
        kept[str(row["bus"])] = {"bus": row["bus"], **{c: row[c] for c in _LINE_COLUMNS}}
    op.drop_table("bus_lines")
    old = _bus_lines_table(keyed_by_line=False)
    old.create(connection)
    if kept:
        connection.execute(sa.insert(old), list(kept.values()))

    with op.batch_alter_table("runs") as batch:
        batch.drop_column("site")
    with op.batch_alter_table("relay_journal") as batch:
        batch.drop_index("ix_relay_journal_line_off_at")
        batch.create_index("ix_relay_journal_bus_off_at", ["bus", "off_at"])
        batch.drop_column("line")
        batch.drop_column("site")
