"""Per-pass summaries of the field (app.services.summaries): fixed-width time tiles with, per
magnetometer axis, min, max, sum and sum of squares, so that ``/series`` over a long span reads
a few hundred bytes per pass instead of decoding its samples.

One row per (pass, tile width); the tiles are a packed little-endian array in ``data``
(``app.services.summaries.TILE_DTYPE``). Written in the transaction that stores the pass,
deleted with it (cascade).
"""

from __future__ import annotations

from sqlalchemy import JSON, Boolean, Double, ForeignKey, Index, Integer, LargeBinary
from sqlalchemy.orm import Mapped, mapped_column

from .base import Base, BigId


class PassSummary(Base):
    """The tiles of one pass at one tile width."""

    __tablename__ = "pass_summaries"
    __table_args__ = (
        Index(
            "ix_pass_summaries_spacecraft_id_level_s_start_unix",
            "spacecraft_id",
            "level_s",
            "start_unix",
        ),
    )

    pass_id: Mapped[int] = mapped_column(
        BigId, ForeignKey("passes.id", ondelete="CASCADE"), primary_key=True
    )
    #: tile width, seconds (tiles start at multiples of it since the Unix epoch)
    level_s: Mapped[int] = mapped_column(Integer, primary_key=True)
    spacecraft_id: Mapped[int] = mapped_column(
        BigId, ForeignKey("spacecraft.id", ondelete="CASCADE")
    )
    #: the pass's first and last sample times (Unix s)
    start_unix: Mapped[float] = mapped_column(Double)
    end_unix: Mapped[float] = mapped_column(Double)
    #: layout version of ``data`` (rows of another version are ignored and rebuilt)
    version: Mapped[int] = mapped_column(Integer)
    tiles: Mapped[int] = mapped_column(Integer)
    #: the mode labels the tiles' mode codes index
    modes: Mapped[list[str]] = mapped_column(JSON)
    #: True: the statistics are of b + the pass's ob_* columns; False: of b alone (the
    #: recorded uplinks are added when read)
    onboard_included: Mapped[bool] = mapped_column(Boolean)
    data: Mapped[bytes] = mapped_column(LargeBinary)
