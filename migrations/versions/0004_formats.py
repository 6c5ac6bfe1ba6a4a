"""OMM element sets in the TLE history: the kind of each record (tle | omm), its element set
number, catalogue number and OMM fields; the TLE lines become optional (an OMM whose catalogue
number no TLE can carry has none).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-20
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("tles") as batch:
        batch.add_column(
            sa.Column("kind", sa.String(length=8), nullable=False, server_default="tle")
        )
        batch.add_column(sa.Column("norad_id", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("element_set_no", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("omm", sa.JSON(), nullable=True))
        batch.alter_column("line1", existing_type=sa.String(length=69), nullable=True)
        batch.alter_column("line2", existing_type=sa.String(length=69), nullable=True)


def downgrade() -> None:
    op.execute("DELETE FROM tles WHERE line1 IS NULL OR line2 IS NULL")
    with op.batch_alter_table("tles") as batch:
        batch.alter_column("line2", existing_type=sa.String(length=69), nullable=False)
        batch.alter_column("line1", existing_type=sa.String(length=69), nullable=False)
        batch.drop_column("omm")
        batch.drop_column("element_set_no")
        batch.drop_column("norad_id")
        batch.drop_column("kind")
