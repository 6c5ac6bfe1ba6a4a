"""Element sets of the TLE history from either source: two-line TLEs or CCSDS OMM records.

An OMM is stored with its fields (CelesTrak GP JSON), its catalogue and element set numbers and
its epoch; it is rebuilt with ``sgp4init`` from those fields, so catalogue numbers no TLE can
carry work end to end.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import TleRecord
from app.errors import InvalidTleError
from calib_core import OmmElements, OmmError, Tle, parse_omm_records, parse_omm_text, parse_tle

#: request content types that carry a raw OMM (XML, or KVN as plain text)
OMM_CONTENT_TYPES = ("application/xml", "text/xml", "text/plain")


def _invalid(exc: OmmError, prefix: str) -> InvalidTleError:
    if not exc.field:
        where = prefix
    elif exc.field.startswith("["):
        where = prefix + exc.field
    else:
        where = f"{prefix}.{exc.field}"
    return InvalidTleError(str(exc), errors=[{"field": where, "message": str(exc)}])


def omm_from_json(value: Any, *, field_name: str = "omm") -> list[OmmElements]:
    """The element sets of an ``{"omm": ...}`` member (one GP object or a list)."""
    try:
        return parse_omm_records(value)
    except OmmError as exc:
        raise _invalid(exc, field_name) from None


def omm_from_text(text: str, *, field_name: str = "body") -> list[OmmElements]:
    """The element sets of a raw OMM body (XML or KVN; JSON also read)."""
    try:
        return parse_omm_text(text)
    except OmmError as exc:
        raise _invalid(exc, field_name) from None


def new_record(spacecraft_id: int, el: Tle) -> TleRecord:
    if isinstance(el, OmmElements):
        return TleRecord(
            spacecraft_id=spacecraft_id,
            epoch_unix=el.epoch_unix,
            line1=el.line1 or None,
            line2=el.line2 or None,
            kind="omm",
            norad_id=el.norad_id,
            element_set_no=el.element_set_no,
            omm=el.to_json(),
        )
    return TleRecord(
        spacecraft_id=spacecraft_id,
        epoch_unix=el.epoch_unix,
        line1=el.line1,
        line2=el.line2,
        kind="tle",
        norad_id=el.norad_id,
        element_set_no=int(el.satrec.elnum),
    )


def find_record(session: Session, spacecraft_id: int, el: Tle) -> TleRecord | None:
    """The stored record of the same element set: same lines (TLE) or same fields (OMM)."""
    q = select(TleRecord).where(TleRecord.spacecraft_id == spacecraft_id)
    if el.line1:  # the unique (lines) key: an OMM written as the same TLE is that record
        same = q.where(TleRecord.line1 == el.line1, TleRecord.line2 == el.line2)
        found = session.execute(same).scalars().first()
        if found is not None or not isinstance(el, OmmElements):
            return found
    if not isinstance(el, OmmElements):
        return None
    q = q.where(TleRecord.kind == "omm", TleRecord.epoch_unix == el.epoch_unix)
    want = el.to_json()
    return next((r for r in session.execute(q).scalars() if r.omm == want), None)


def element_set(rec: TleRecord) -> Tle:
    """The stored record as an element set ready for SGP4."""
    if rec.kind == "omm" and rec.omm is not None:
        return parse_omm_records(rec.omm)[0]
    assert rec.line1 is not None and rec.line2 is not None
    return parse_tle(rec.line1, rec.line2)


def record_norad_id(rec: TleRecord) -> int:
    if rec.norad_id is not None:
        return rec.norad_id
    return element_set(rec).norad_id
