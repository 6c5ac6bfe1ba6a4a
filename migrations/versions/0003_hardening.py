"""64-bit ids on PostgreSQL (SQLite's INTEGER is 64-bit already).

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


def upgrade() -> None:
    _id_types("bigint")


def downgrade() -> None:
    _id_types("integer")
