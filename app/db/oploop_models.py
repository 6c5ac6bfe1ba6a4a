"""ORM models of the operator's loop: bias approvals and their uplinks, the audit log, the
event log (the source of webhooks and of ``GET /events``), webhooks with their delivery log,
and the spacecraft a key is limited to.

Bookkeeping timestamps are aware UTC datetimes; the on-board effective time of an uplink is a
float64 Unix second like every sample time (``effective_unix``).
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import JSON, Boolean, Double, ForeignKey, Index, Integer, String, Text
from sqlalchemy.orm import Mapped, mapped_column

from .base import Base, BigId
from .types import UtcDateTime, utcnow


class BiasApproval(Base):
    """An estimate approved for uplink: the values approved are copied (the estimate row is
    the reference, these are what the operator saw and approved)."""

    __tablename__ = "bias_approvals"
    __table_args__ = (Index("ix_bias_approvals_spacecraft_id_id", "spacecraft_id", "id"),)

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    spacecraft_id: Mapped[int] = mapped_column(
        BigId, ForeignKey("spacecraft.id", ondelete="CASCADE")
    )
    estimate_id: Mapped[int] = mapped_column(BigId, ForeignKey("estimates.id", ondelete="RESTRICT"))
    #: [3] nT, magnetometer frame (the total bias: estimates are always of raw = b + ob)
    bias_nT: Mapped[list[float]] = mapped_column(JSON)
    sigma_nT: Mapped[list[float]] = mapped_column(JSON)
    #: [3] sensor counts, round half away from zero of bias_nT * counts_per_nT; null without
    #: ``sensor.counts_per_nT``
    counts: Mapped[list[int] | None] = mapped_column(JSON, nullable=True)
    counts_per_nT: Mapped[float | None] = mapped_column(Double, nullable=True)
    approved_by_key_id: Mapped[int] = mapped_column(BigId)
    approved_by: Mapped[str] = mapped_column(String(200))
    approved_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)
    #: set when the operator records the uplink
    uplinked_at: Mapped[dt.datetime | None] = mapped_column(UtcDateTime(), nullable=True)
    uplinked_by_key_id: Mapped[int | None] = mapped_column(BigId, nullable=True)
    uplinked_by: Mapped[str | None] = mapped_column(String(200), nullable=True)
    #: the time the uplinked bias takes effect on board (Unix s UTC)
    effective_unix: Mapped[float | None] = mapped_column(Double, nullable=True)
    note: Mapped[str | None] = mapped_column(String(500), nullable=True)


class AuditEntry(Base):
    """One successful write: who (key id and name), what (method, route template, the ids of
    the path and of what was created), when, and from where (client address)."""

    __tablename__ = "audit_log"
    __table_args__ = (Index("ix_audit_log_at", "at"),)

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)
    key_id: Mapped[int | None] = mapped_column(BigId, nullable=True)
    key_name: Mapped[str | None] = mapped_column(String(200), nullable=True)
    role: Mapped[str | None] = mapped_column(String(16), nullable=True)
    method: Mapped[str] = mapped_column(String(10))
    route: Mapped[str] = mapped_column(String(300))
    action: Mapped[str] = mapped_column(String(100))
    status: Mapped[int] = mapped_column(Integer)
    spacecraft_id: Mapped[int | None] = mapped_column(BigId, nullable=True, index=True)
    #: path parameters and the ids in the answer (``id``, ``job_id``, ...), never a secret
    target: Mapped[dict[str, Any]] = mapped_column(JSON)
    client: Mapped[str | None] = mapped_column(String(100), nullable=True)
    request_id: Mapped[str | None] = mapped_column(String(128), nullable=True)


class Event(Base):
    """One event (docs/http.md, "Event types"); ``id`` orders the stream."""

    __tablename__ = "events"
    __table_args__ = (Index("ix_events_spacecraft_id_id", "spacecraft_id", "id"),)

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    type: Mapped[str] = mapped_column(String(40))
    spacecraft_id: Mapped[int | None] = mapped_column(BigId, nullable=True)
    data: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)


class Webhook(Base):
    """A registered receiver. ``secret`` (``whsec_`` + base64) signs the deliveries; it has to
    be kept to sign, and it is shown once, at registration."""

    __tablename__ = "webhooks"

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    url: Mapped[str] = mapped_column(String(2000))
    events: Mapped[list[str]] = mapped_column(JSON)
    secret: Mapped[str] = mapped_column(String(100))
    active: Mapped[bool] = mapped_column(Boolean, default=True)
    created_by: Mapped[str | None] = mapped_column(String(200), nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)


class WebhookDelivery(Base):
    """One delivery attempt of one event to one webhook."""

    __tablename__ = "webhook_deliveries"
    __table_args__ = (Index("ix_webhook_deliveries_webhook_id_id", "webhook_id", "id"),)

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    webhook_id: Mapped[int] = mapped_column(BigId, ForeignKey("webhooks.id", ondelete="CASCADE"))
    event_id: Mapped[int] = mapped_column(BigId, ForeignKey("events.id", ondelete="CASCADE"))
    job_id: Mapped[int | None] = mapped_column(BigId, nullable=True)
    attempt: Mapped[int] = mapped_column(Integer)
    message_id: Mapped[str] = mapped_column(String(100))
    ok: Mapped[bool] = mapped_column(Boolean)
    status_code: Mapped[int | None] = mapped_column(Integer, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    duration_ms: Mapped[float] = mapped_column(Double)
    at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)


class KeySpacecraft(Base):
    """A key limited to some spacecraft has one row per spacecraft; a key without rows sees
    the whole fleet."""

    __tablename__ = "api_key_spacecraft"

    key_id: Mapped[int] = mapped_column(
        BigId, ForeignKey("api_keys.id", ondelete="CASCADE"), primary_key=True
    )
    spacecraft_id: Mapped[int] = mapped_column(
        BigId, ForeignKey("spacecraft.id", ondelete="CASCADE"), primary_key=True
    )
