"""Geomagnetic indices (Kp, Dst) for quiet-time selection, stored once for the fleet.

Revision ID: 0010
Revises: 0009
Create Date: 2027-03-01
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa

#: 64-bit ids (INTEGER on SQLite, where it is 64-bit)
_BIGID = sa.BigInteger().with_variant(sa.Integer(), "sqlite")
from alembic import op

revision: str = "0010"
down_revision: str | None = "0009"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "geomagnetic_indices",
        sa.Column("id", _BIGID, autoincrement=True, nullable=False),
        sa.Column("kind", sa.String(length=8), nullable=False),
        sa.Column("time_unix", sa.Double(), nullable=False),
        sa.Column("value", sa.Double(), nullable=False),
        sa.Column("uploaded_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_geomagnetic_indices")),
        sa.UniqueConstraint(
            "kind", "time_unix", name=op.f("uq_geomagnetic_indices_kind_time_unix")
        ),
    )


def downgrade() -> None:
    op.drop_table("geomagnetic_indices")
