"""The current bias, kept up to date as estimates are stored.

``current_bias`` holds, per spacecraft, four slots: ``latest`` (the latest accepted estimate)
and ``x``, ``y``, ``z`` (the latest accepted estimate valid on that axis), "latest" meaning the
greatest (epoch, id) as everywhere (app.services.estimates). A slot row is written in the same
transaction as the estimate that takes it over, so reading the current bias costs one indexed
query whatever the length of the history. ``magbias rebuild-current`` recomputes the table from
``estimates``.
"""

from __future__ import annotations

from sqlalchemy import Double, ForeignKey, String
from sqlalchemy.orm import Mapped, mapped_column

from .base import Base, BigId

#: the slots of a spacecraft: the latest accepted estimate, then one per axis
CURRENT_SLOTS: tuple[str, ...] = ("latest", "x", "y", "z")


class CurrentBiasSlot(Base):
    """One slot of a spacecraft's current bias: which estimate fills it."""

    __tablename__ = "current_bias"

    spacecraft_id: Mapped[int] = mapped_column(
        BigId, ForeignKey("spacecraft.id", ondelete="CASCADE"), primary_key=True
    )
    #: ``latest``, ``x``, ``y`` or ``z``
    slot: Mapped[str] = mapped_column(String(8), primary_key=True)
    estimate_id: Mapped[int] = mapped_column(BigId, ForeignKey("estimates.id", ondelete="CASCADE"))
    #: the estimate's epoch (Unix s UTC), to compare a newly stored estimate without a join
    epoch_unix: Mapped[float] = mapped_column(Double)
