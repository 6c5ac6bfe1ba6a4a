"""The hash of the raw upload body with each pass, so an identical re-upload is answered before
parsing (app.services.passes.upload_hasher). Passes stored before have none.

Revision ID: 0012
Revises: 0011
Create Date: 2027-02-10
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0012"
down_revision: str | None = "0011"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("passes") as batch:
        batch.add_column(sa.Column("body_hash", sa.String(length=64), nullable=True))
    op.create_index("ix_passes_spacecraft_id_body_hash", "passes", ["spacecraft_id", "body_hash"])


def downgrade() -> None:
    op.drop_index("ix_passes_spacecraft_id_body_hash", table_name="passes")
    with op.batch_alter_table("passes") as batch:
        batch.drop_column("body_hash")
