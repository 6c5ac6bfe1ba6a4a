"""ORM models (SQLAlchemy 2). Tables are created only by the Alembic migrations in migrations/.

Times of samples are float64 Unix seconds UTC (``*_unix`` columns, double precision); bookkeeping
timestamps (``created_at``) are timezone-aware UTC datetimes. The samples of a pass are one
compressed columnar blob (``app.storage.codec``) in ``pass_data``, apart from the metadata in
``passes`` so that listings never load blobs.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import (
    JSON,
    Double,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    UniqueConstraint,
)
from sqlalchemy.orm import Mapped, mapped_column

from .base import Base, BigId
from .types import UtcDateTime, utcnow


class Spacecraft(Base):
    __tablename__ = "spacecraft"

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    norad_id: Mapped[int] = mapped_column(Integer, index=True)
    #: the full normalised configuration (app.spacecraft_config.SpacecraftConfig, defaults filled)
    config: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)


class TleRecord(Base):
    """One element set of a spacecraft's TLE history (every posted TLE or OMM is kept).

    ``kind`` is ``tle`` or ``omm``; an OMM keeps its fields (``omm``, CelesTrak GP JSON) and
    the equivalent TLE lines only when a TLE can carry its catalogue number (<= 339999)."""

    __tablename__ = "tles"
    __table_args__ = (UniqueConstraint("spacecraft_id", "line1", "line2"),)

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    spacecraft_id: Mapped[int] = mapped_column(
        BigId, ForeignKey("spacecraft.id", ondelete="CASCADE"), index=True
    )
    epoch_unix: Mapped[float] = mapped_column(Double)
    line1: Mapped[str | None] = mapped_column(String(69), nullable=True)
    line2: Mapped[str | None] = mapped_column(String(69), nullable=True)
    kind: Mapped[str] = mapped_column(String(8), default="tle", server_default="tle")
    norad_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    element_set_no: Mapped[int | None] = mapped_column(Integer, nullable=True)
    omm: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)


class Pass(Base):
    """Metadata of one uploaded pass; the samples are in :class:`PassData`."""

    __tablename__ = "passes"
    __table_args__ = (
        UniqueConstraint("spacecraft_id", "content_hash"),
        Index("ix_passes_spacecraft_id_start_unix", "spacecraft_id", "start_unix"),
        Index("ix_passes_spacecraft_id_body_hash", "spacecraft_id", "body_hash"),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    spacecraft_id: Mapped[int] = mapped_column(
        BigId, ForeignKey("spacecraft.id", ondelete="CASCADE")
    )
    start_unix: Mapped[float] = mapped_column(Double)
    end_unix: Mapped[float] = mapped_column(Double)
    sample_count: Mapped[int] = mapped_column(Integer)
    #: sorted list of the attitude-mode labels present
    modes: Mapped[list[str]] = mapped_column(JSON)
    #: names of the optional column groups present (quaternion, ephemeris, mtq, temperature)
    columns: Mapped[list[str]] = mapped_column(JSON)
    #: sha256 hex of the canonical sample serialisation (app.storage.codec.content_hash)
    content_hash: Mapped[str] = mapped_column(String(64))
    #: sha256 hex of the raw upload body under its parse key (app.services.passes.upload_hasher);
    #: recognises an identical re-upload before parsing. None for passes stored otherwise
    body_hash: Mapped[str | None] = mapped_column(String(64), nullable=True)
    #: size of the stored blob, bytes
    stored_bytes: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)


class PassData(Base):
    """The encoded samples of a pass (app.storage.codec format)."""

    __tablename__ = "pass_data"

    pass_id: Mapped[int] = mapped_column(
        BigId, ForeignKey("passes.id", ondelete="CASCADE"), primary_key=True
    )
    blob: Mapped[bytes] = mapped_column(LargeBinary)


class ApiKey(Base):
    """An API key: only the sha256 of the key is stored, never the key."""

    __tablename__ = "api_keys"

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    role: Mapped[str] = mapped_column(String(16))
    #: the first characters of the key, shown in listings to recognise it
    prefix: Mapped[str] = mapped_column(String(16))
    key_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)
    revoked_at: Mapped[dt.datetime | None] = mapped_column(UtcDateTime(), nullable=True)
    #: the last authenticated use (recorded at most once a minute)
    last_used_at: Mapped[dt.datetime | None] = mapped_column(UtcDateTime(), nullable=True)


class UiSession(Base):
    """A dashboard sign-in (app.ui.auth): the cookie holds a random token, only its sha256 is
    stored. It ends at ``expires_at``, after an idle timeout, on sign-out and when its key is
    revoked (``ended_at``)."""

    __tablename__ = "ui_sessions"

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    token_sha256: Mapped[str] = mapped_column(String(64), unique=True)
    key_id: Mapped[int] = mapped_column(
        BigId, ForeignKey("api_keys.id", ondelete="CASCADE"), index=True
    )
    created_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)
    last_seen_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)
    expires_at: Mapped[dt.datetime] = mapped_column(UtcDateTime())
    ended_at: Mapped[dt.datetime | None] = mapped_column(UtcDateTime(), nullable=True)
