"""Geomagnetic indices (Kp, Dst), stored once for the whole fleet.

One row per index value: ``kind`` (``kp`` or ``dst``), the start of the interval it holds for
(Unix s UTC; Kp 3 h, Dst 1 h) and the value (Kp 0-9, Dst nT). An upload replaces every stored
value of its kind inside the uploaded span (app.services.indices).
"""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import Double, String, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from .base import Base, BigId
from .types import UtcDateTime, utcnow


class GeomagneticIndexValue(Base):
    """One value of a geomagnetic index."""

    __tablename__ = "geomagnetic_indices"
    __table_args__ = (UniqueConstraint("kind", "time_unix"),)

    id: Mapped[int] = mapped_column(BigId, primary_key=True, autoincrement=True)
    #: ``kp`` or ``dst``
    kind: Mapped[str] = mapped_column(String(8))
    #: start of the interval the value holds for (Unix s UTC)
    time_unix: Mapped[float] = mapped_column(Double)
    value: Mapped[float] = mapped_column(Double)
    uploaded_at: Mapped[datetime] = mapped_column(UtcDateTime(), default=utcnow)
