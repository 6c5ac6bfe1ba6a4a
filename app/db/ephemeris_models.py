"""Uploaded CCSDS OEM ephemerides, one row per message: its span, frame and the message itself
(zstd-compressed UTF-8, as posted, so it is re-read exactly as the sender wrote it)."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import Double, ForeignKey, Index, Integer, LargeBinary, String
from sqlalchemy.orm import Mapped, mapped_column

from .base import Base, BigId
from .types import UtcDateTime, utcnow


class EphemerisRecord(Base):
    """One OEM of a spacecraft. ``start_unix`` .. ``end_unix`` is the span its segments serve
    (their useable spans); ``frame`` the REF_FRAME (segments' frames joined by ',')."""

    __tablename__ = "ephemerides"
    __table_args__ = (
        Index("ix_ephemerides_spacecraft_id_start_unix", "spacecraft_id", "start_unix"),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    spacecraft_id: Mapped[int] = mapped_column(
        BigId, ForeignKey("spacecraft.id", ondelete="CASCADE")
    )
    start_unix: Mapped[float] = mapped_column(Double)
    end_unix: Mapped[float] = mapped_column(Double)
    frame: Mapped[str] = mapped_column(String(64))
    object_name: Mapped[str] = mapped_column(String(200))
    segments: Mapped[int] = mapped_column(Integer)
    states: Mapped[int] = mapped_column(Integer)
    #: the message as posted, zstd-compressed
    data: Mapped[bytes] = mapped_column(LargeBinary)
    created_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)
