"""CCSDS OEM ephemerides of a spacecraft: stored as posted (compressed), one row per message,
and read back for the estimators (which prefer them to the TLE where they cover a sample)."""

from __future__ import annotations

import zstandard
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db.ephemeris_models import EphemerisRecord
from app.errors import InvalidEphemerisError
from app.services import spacecraft as sc_svc
from calib_core import Oem, OemError, parse_oem

#: content types of a raw OEM body (XML, or KVN as plain text)
OEM_CONTENT_TYPES = ("application/xml", "text/xml", "text/plain")


def source_label(record_id: int) -> str:
    """How results name an stored OEM in ``ephemeris_sources``."""
    return f"oem:{record_id}"


def parse(text: str) -> Oem:
    """The OEM of a request body, or a 422 naming the line and keyword."""
    try:
        return parse_oem(text)
    except OemError as exc:
        where = exc.field or "body"
        if exc.line is not None:
            where = f"body line {exc.line}" + (f" ({exc.field})" if exc.field else "")
        raise InvalidEphemerisError(
            str(exc),
            errors=[{"field": where, "line": exc.line, "keyword": exc.field, "message": str(exc)}],
        ) from None


def add(session: Session, spacecraft_id: int, text: str) -> EphemerisRecord:
    """Parse, check and store one OEM message."""
    sc_svc.get(session, spacecraft_id)
    oem = parse(text)
    rec = EphemerisRecord(
        spacecraft_id=spacecraft_id,
        start_unix=oem.start_unix,
        end_unix=oem.end_unix,
        frame=oem.frame,
        object_name=oem.segments[0].object_name[:200],
        segments=len(oem.segments),
        states=sum(s.t_unix.size for s in oem.segments),
        data=zstandard.ZstdCompressor(level=10).compress(text.encode("utf-8")),
    )
    session.add(rec)
    session.commit()
    return rec


def list_records(
    session: Session, spacecraft_id: int, *, limit: int | None = None, offset: int = 0
) -> tuple[list[EphemerisRecord], int]:
    """The spacecraft's OEMs, earliest span first, and their number."""
    sc_svc.get(session, spacecraft_id)
    base = select(EphemerisRecord).where(EphemerisRecord.spacecraft_id == spacecraft_id)
    total = session.execute(select(func.count()).select_from(base.subquery())).scalar_one()
    q = base.order_by(EphemerisRecord.start_unix, EphemerisRecord.id).offset(offset)
    if limit is not None:
        q = q.limit(limit)
    return list(session.execute(q).scalars()), int(total)


def oems_for(session: Session, spacecraft_id: int, from_unix: float, to_unix: float) -> list[Oem]:
    """The OEMs whose span meets [from, to], newest upload first (the first covering a sample
    serves it), each labelled ``oem:<id>``."""
    q = (
        select(EphemerisRecord)
        .where(
            EphemerisRecord.spacecraft_id == spacecraft_id,
            EphemerisRecord.start_unix <= to_unix,
            EphemerisRecord.end_unix >= from_unix,
        )
        .order_by(EphemerisRecord.id.desc())
    )
    out = []
    for rec in session.execute(q).scalars():
        text = zstandard.ZstdDecompressor().decompress(rec.data).decode("utf-8")
        out.append(parse_oem(text, source=source_label(rec.id)))
    return out
