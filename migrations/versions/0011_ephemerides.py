"""Uploaded CCSDS OEM ephemerides (one row per message, the message compressed).

Revision ID: 0011
Revises: 0010
Create Date: 2027-02-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

#: 64-bit ids (INTEGER on SQLite, where it is 64-bit)
_BIGID = sa.BigInteger().with_variant(sa.Integer(), "sqlite")

revision: str = "0011"
down_revision: str | None = "0010"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "ephemerides",
        sa.Column("id", _BIGID, nullable=False),
        sa.Column("spacecraft_id", _BIGID, nullable=False),
        sa.Column("start_unix", sa.Double(), nullable=False),
        sa.Column("end_unix", sa.Double(), nullable=False),
        sa.Column("frame", sa.String(length=64), nullable=False),
        sa.Column("object_name", sa.String(length=200), nullable=False),
        sa.Column("segments", sa.Integer(), nullable=False),
        sa.Column("states", sa.Integer(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["spacecraft_id"],
            ["spacecraft.id"],
            name=op.f("fk_ephemerides_spacecraft_id_spacecraft"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_ephemerides")),
    )
    op.create_index(
        "ix_ephemerides_spacecraft_id_start_unix",
        "ephemerides",
        ["spacecraft_id", "start_unix"],
    )


def downgrade() -> None:
    op.drop_index("ix_ephemerides_spacecraft_id_start_unix", table_name="ephemerides")
    op.drop_table("ephemerides")
