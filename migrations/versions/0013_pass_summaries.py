"""Per-pass summaries of the field (tiles of 60 s and 1 h: per axis min, max, sum, sum of
squares, count and time bounds) for ``/series`` over long spans. Passes stored before have
none until ``magbias rebuild-summaries`` (their series is computed from the samples meanwhile).

Revision ID: 0013
Revises: 0012
Create Date: 2027-03-10
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

#: 64-bit ids (INTEGER on SQLite, where it is 64-bit)
_BIGID = sa.BigInteger().with_variant(sa.Integer(), "sqlite")

revision: str = "0013"
down_revision: str | None = "0012"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "pass_summaries",
        sa.Column("pass_id", _BIGID, nullable=False),
        sa.Column("level_s", sa.Integer(), nullable=False),
        sa.Column("spacecraft_id", _BIGID, nullable=False),
        sa.Column("start_unix", sa.Double(), nullable=False),
        sa.Column("end_unix", sa.Double(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("tiles", sa.Integer(), nullable=False),
        sa.Column("modes", sa.JSON(), nullable=False),
        sa.Column("onboard_included", sa.Boolean(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(
            ["pass_id"],
            ["passes.id"],
            name=op.f("fk_pass_summaries_pass_id_passes"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["spacecraft_id"],
            ["spacecraft.id"],
            name=op.f("fk_pass_summaries_spacecraft_id_spacecraft"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("pass_id", "level_s", name=op.f("pk_pass_summaries")),
    )
    op.create_index(
        "ix_pass_summaries_spacecraft_id_level_s_start_unix",
        "pass_summaries",
        ["spacecraft_id", "level_s", "start_unix"],
    )


def downgrade() -> None:
    op.drop_index(
        "ix_pass_summaries_spacecraft_id_level_s_start_unix", table_name="pass_summaries"
    )
    op.drop_table("pass_summaries")
