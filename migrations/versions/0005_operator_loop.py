"""The operator's loop: bias approvals and uplinks, audit log, events, webhooks and their
delivery log, keys limited to spacecraft.

Revision ID: 0005
Revises: 0004
Create Date: 2027-01-10
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa

#: 64-bit ids (INTEGER on SQLite, where it is 64-bit and keeps the rowid primary key)
_BIGID = sa.BigInteger().with_variant(sa.Integer(), "sqlite")
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _ts() -> sa.DateTime:
    return sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "bias_approvals",
        sa.Column("id", _BIGID, nullable=False),
        sa.Column("spacecraft_id", _BIGID, nullable=False),
        sa.Column("estimate_id", _BIGID, nullable=False),
        sa.Column("bias_nT", sa.JSON(), nullable=False),
        sa.Column("sigma_nT", sa.JSON(), nullable=False),
        sa.Column("counts", sa.JSON(), nullable=True),
        sa.Column("counts_per_nT", sa.Double(), nullable=True),
        sa.Column("approved_by_key_id", _BIGID, nullable=False),
        sa.Column("approved_by", sa.String(length=200), nullable=False),
        sa.Column("approved_at", _ts(), nullable=False),
        sa.Column("uplinked_at", _ts(), nullable=True),
        sa.Column("uplinked_by_key_id", _BIGID, nullable=True),
        sa.Column("uplinked_by", sa.String(length=200), nullable=True),
        sa.Column("effective_unix", sa.Double(), nullable=True),
        sa.Column("note", sa.String(length=500), nullable=True),
        sa.ForeignKeyConstraint(
            ["spacecraft_id"],
            ["spacecraft.id"],
            name=op.f("fk_bias_approvals_spacecraft_id_spacecraft"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["estimate_id"],
            ["estimates.id"],
            name=op.f("fk_bias_approvals_estimate_id_estimates"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_bias_approvals")),
    )
    op.create_index(
        "ix_bias_approvals_spacecraft_id_id", "bias_approvals", ["spacecraft_id", "id"]
    )
    op.create_table(
        "audit_log",
        sa.Column("id", _BIGID, nullable=False),
        sa.Column("at", _ts(), nullable=False),
        sa.Column("key_id", _BIGID, nullable=True),
        sa.Column("key_name", sa.String(length=200), nullable=True),
        sa.Column("role", sa.String(length=16), nullable=True),
        sa.Column("method", sa.String(length=10), nullable=False),
        sa.Column("route", sa.String(length=300), nullable=False),
        sa.Column("action", sa.String(length=100), nullable=False),
        sa.Column("status", sa.Integer(), nullable=False),
        sa.Column("spacecraft_id", _BIGID, nullable=True),
        sa.Column("target", sa.JSON(), nullable=False),
        sa.Column("client", sa.String(length=100), nullable=True),
        sa.Column("request_id", sa.String(length=128), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_audit_log")),
    )
    op.create_index("ix_audit_log_at", "audit_log", ["at"])
    op.create_index(op.f("ix_audit_log_spacecraft_id"), "audit_log", ["spacecraft_id"])
    op.create_table(
        "events",
        sa.Column("id", _BIGID, nullable=False),
        sa.Column("type", sa.String(length=40), nullable=False),
        sa.Column("spacecraft_id", _BIGID, nullable=True),
        sa.Column("data", sa.JSON(), nullable=False),
        sa.Column("created_at", _ts(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_events")),
    )
    op.create_index("ix_events_spacecraft_id_id", "events", ["spacecraft_id", "id"])
    op.create_table(
        "webhooks",
        sa.Column("id", _BIGID, nullable=False),
        sa.Column("url", sa.String(length=2000), nullable=False),
        sa.Column("events", sa.JSON(), nullable=False),
        sa.Column("secret", sa.String(length=100), nullable=False),
        sa.Column("active", sa.Boolean(), nullable=False),
        sa.Column("created_by", sa.String(length=200), nullable=True),
        sa.Column("created_at", _ts(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_webhooks")),
    )
    op.create_table(
        "webhook_deliveries",
        sa.Column("id", _BIGID, nullable=False),
        sa.Column("webhook_id", _BIGID, nullable=False),
        sa.Column("event_id", _BIGID, nullable=False),
        sa.Column("job_id", _BIGID, nullable=True),
        sa.Column("attempt", sa.Integer(), nullable=False),
        sa.Column("message_id", sa.String(length=100), nullable=False),
        sa.Column("ok", sa.Boolean(), nullable=False),
        sa.Column("status_code", sa.Integer(), nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("duration_ms", sa.Double(), nullable=False),
        sa.Column("at", _ts(), nullable=False),
        sa.ForeignKeyConstraint(
            ["webhook_id"],
            ["webhooks.id"],
            name=op.f("fk_webhook_deliveries_webhook_id_webhooks"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["event_id"],
            ["events.id"],
            name=op.f("fk_webhook_deliveries_event_id_events"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_webhook_deliveries")),
    )
    op.create_index(
        "ix_webhook_deliveries_webhook_id_id", "webhook_deliveries", ["webhook_id", "id"]
    )
    op.create_table(
        "api_key_spacecraft",
        sa.Column("key_id", _BIGID, nullable=False),
        sa.Column("spacecraft_id", _BIGID, nullable=False),
        sa.ForeignKeyConstraint(
            ["key_id"],
            ["api_keys.id"],
            name=op.f("fk_api_key_spacecraft_key_id_api_keys"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["spacecraft_id"],
            ["spacecraft.id"],
            name=op.f("fk_api_key_spacecraft_spacecraft_id_spacecraft"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("key_id", "spacecraft_id", name=op.f("pk_api_key_spacecraft")),
    )


def downgrade() -> None:
    op.drop_table("api_key_spacecraft")
    op.drop_index("ix_webhook_deliveries_webhook_id_id", table_name="webhook_deliveries")
    op.drop_table("webhook_deliveries")
    op.drop_table("webhooks")
    op.drop_index("ix_events_spacecraft_id_id", table_name="events")
    op.drop_table("events")
    op.drop_index(op.f("ix_audit_log_spacecraft_id"), table_name="audit_log")
    op.drop_index("ix_audit_log_at", table_name="audit_log")
    op.drop_table("audit_log")
    op.drop_index("ix_bias_approvals_spacecraft_id_id", table_name="bias_approvals")
    op.drop_table("bias_approvals")
