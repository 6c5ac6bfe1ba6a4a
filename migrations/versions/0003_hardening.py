"""64-bit ids on PostgreSQL (SQLite's INTEGER is 64-bit already); last use of API keys;
server-side dashboard sessions.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-20
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: (table, column, has its own sequence)
_ID_COLUMNS: tuple[tuple[str, str, bool], ...] = (
    ("spacecraft", "id", True),
    ("tles", "id", True),
    ("tles", "spacecraft_id", False),
    ("passes", "id", True),
    ("passes", "spacecraft_id", False),
    ("pass_data", "pass_id", False),
    ("api_keys", "id", True),
    ("jobs", "id", True),
    ("jobs", "spacecraft_id", False),
    ("estimates", "id", True),
    ("estimates", "spacecraft_id", False),
    ("estimates", "job_id", False),
)


def _id_types(to: str) -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    new, old = (sa.BigInteger(), sa.Integer()) if to == "bigint" else (sa.Integer(), sa.BigInteger())
    for table, column, sequence in _ID_COLUMNS:
        op.alter_column(table, column, type_=new, existing_type=old)
        if sequence:
            op.execute(
                f"ALTER SEQUENCE {table}_{column}_seq AS {'bigint' if to == 'bigint' else 'integer'}"
            )


def _id() -> sa.types.TypeEngine[int]:
    return sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def upgrade() -> None:
    _id_types("bigint")
    with op.batch_alter_table("api_keys") as batch:
        batch.add_column(sa.Column("last_used_at", sa.DateTime(timezone=True), nullable=True))
    op.create_table(
        "ui_sessions",
        sa.Column("id", _id(), nullable=False),
        sa.Column("token_sha256", sa.String(length=64), nullable=False),
        sa.Column("key_id", _id(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("last_seen_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(
            ["key_id"],
            ["api_keys.id"],
            name=op.f("fk_ui_sessions_key_id_api_keys"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_ui_sessions")),
        sa.UniqueConstraint("token_sha256", name=op.f("uq_ui_sessions_token_sha256")),
    )
    op.create_index(op.f("ix_ui_sessions_key_id"), "ui_sessions", ["key_id"])


def downgrade() -> None:
    op.drop_index(op.f("ix_ui_sessions_key_id"), table_name="ui_sessions")
    op.drop_table("ui_sessions")
    with op.batch_alter_table("api_keys") as batch:
        batch.drop_column("last_used_at")
    _id_types("integer")
