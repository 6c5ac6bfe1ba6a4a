"""The current bias per spacecraft and axis, maintained as estimates are stored.

Filled from the stored estimates on upgrade (the same rule as ``magbias rebuild-current``).

Revision ID: 0009
Revises: 0005
Create Date: 2027-02-01
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import sqlalchemy as sa

#: 64-bit ids (INTEGER on SQLite, where it is 64-bit)
_BIGID = sa.BigInteger().with_variant(sa.Integer(), "sqlite")
from alembic import op

revision: str = "0009"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_SLOTS = ("latest", "x", "y", "z")


def _fill(conn: sa.Connection) -> None:
    """Per spacecraft, the greatest (epoch, id) accepted estimate per slot (streamed, newest
    first, so the first row seen for a slot is its estimate)."""
    rows = conn.execute(
        sa.text(
            "SELECT id, spacecraft_id, epoch_unix, valid_axes FROM estimates "
            "WHERE accepted ORDER BY spacecraft_id, epoch_unix DESC, id DESC"
        ).execution_options(yield_per=1000)
    )
    best: dict[tuple[int, str], dict[str, Any]] = {}
    for est_id, sc_id, epoch, valid in rows:
        axes = json.loads(valid) if isinstance(valid, str) else valid
        for slot, ok in zip(_SLOTS, (True, *axes), strict=True):
            if ok and (sc_id, slot) not in best:
                best[(sc_id, slot)] = {
                    "spacecraft_id": sc_id,
                    "slot": slot,
                    "estimate_id": est_id,
                    "epoch_unix": epoch,
                }
    if best:
        table = sa.table(
            "current_bias",
            sa.column("spacecraft_id"),
            sa.column("slot"),
            sa.column("estimate_id"),
            sa.column("epoch_unix"),
        )
        conn.execute(table.insert(), list(best.values()))


def upgrade() -> None:
    op.create_table(
        "current_bias",
        sa.Column("spacecraft_id", _BIGID, nullable=False),
        sa.Column("slot", sa.String(length=8), nullable=False),
        sa.Column("estimate_id", _BIGID, nullable=False),
        sa.Column("epoch_unix", sa.Double(), nullable=False),
        sa.ForeignKeyConstraint(
            ["spacecraft_id"],
            ["spacecraft.id"],
            name=op.f("fk_current_bias_spacecraft_id_spacecraft"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["estimate_id"],
            ["estimates.id"],
            name=op.f("fk_current_bias_estimate_id_estimates"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("spacecraft_id", "slot", name=op.f("pk_current_bias")),
    )
    _fill(op.get_bind())


def downgrade() -> None:
    op.drop_table("current_bias")
