"""Spacecraft registry and TLE history."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.db.models import Spacecraft, TleRecord, utcnow
from app.schemas.config import SpacecraftConfig
from app.text_rules import require_name
from calib_core.tle import Tle, TleError, parse_tle

from .errors import DuplicateNameError, InvalidInputError, InvalidTleError, NotFoundError


@dataclass
class SpacecraftView:
    """A spacecraft with its newest TLE and any warnings raised by the last change."""

    spacecraft: Spacecraft
    latest_tle: TleRecord | None
    warnings: list[str] = field(default_factory=list)


def validate_config(
    raw: dict[str, Any] | None, *, default_sensor_range_nT: float | None = None
) -> dict[str, Any]:
    """The full normalised configuration (defaults filled) or InvalidInputError naming the field.

    ``default_sensor_range_nT`` (MAGBIAS_SENSOR_RANGE_NT) fills ``sensor_range_nT`` when the
    caller gives none.
    """
    data = dict(raw or {})
    if default_sensor_range_nT is not None and "sensor_range_nT" not in data:
        data["sensor_range_nT"] = default_sensor_range_nT
    try:
        cfg = SpacecraftConfig.model_validate(data)
    except ValidationError as exc:
        errors = [
            {
                "field": ".".join(["config", *(str(p) for p in e["loc"])]),
                "message": e["msg"],
            }
            for e in exc.errors()
        ]
        first = errors[0] if errors else {"field": "config", "message": str(exc)}
        raise InvalidInputError(
            f"invalid configuration: {first['field']}: {first['message']}", errors=errors
        ) from None
    except ValueError as exc:  # raised by calib_core checks outside a field validator
        raise InvalidInputError(
            f"invalid configuration: {exc}", errors=[{"field": "config", "message": str(exc)}]
        ) from None
    return cfg.model_dump(mode="json")


def merge_patch(target: Any, patch: Any) -> Any:
    """JSON merge-patch (RFC 7396): objects merge recursively, ``null`` deletes, rest replaces."""
    if not isinstance(patch, dict):
        return copy.deepcopy(patch)
    out = copy.deepcopy(target) if isinstance(target, dict) else {}
    for k, v in patch.items():
        if v is None:
            out.pop(k, None)
        else:
            out[k] = merge_patch(out.get(k), v)
    return out


def check_tle(lines: list[str], *, field_name: str = "tle") -> Tle:
    if len(lines) != 2:
        raise InvalidTleError(
            "a TLE is two lines: [line1, line2]",
            errors=[{"field": field_name, "message": "expected [line1, line2]"}],
        )
    try:
        return parse_tle(lines[0], lines[1])
    except TleError as exc:
        raise InvalidTleError(
            str(exc), errors=[{"field": field_name, "message": str(exc)}]
        ) from None


def _norad_warning(tle: Tle, norad_id: int) -> list[str]:
    if tle.norad_id != norad_id:
        return [
            f"the TLE's catalogue number {tle.norad_id} differs from norad_id {norad_id}; "
            "the TLE was stored anyway"
        ]
    return []


def get(session: Session, spacecraft_id: int) -> Spacecraft:
    sc = session.get(Spacecraft, spacecraft_id)
    if sc is None:
        raise NotFoundError(f"spacecraft {spacecraft_id} not found")
    return sc


def latest_tle(session: Session, spacecraft_id: int) -> TleRecord | None:
    return session.execute(
        select(TleRecord)
        .where(TleRecord.spacecraft_id == spacecraft_id)
        .order_by(TleRecord.epoch_unix.desc(), TleRecord.id.desc())
        .limit(1)
    ).scalar_one_or_none()


def view(session: Session, spacecraft_id: int) -> SpacecraftView:
    sc = get(session, spacecraft_id)
    return SpacecraftView(sc, latest_tle(session, sc.id))


def list_views(session: Session, *, limit: int, offset: int) -> tuple[list[SpacecraftView], int]:
    total = session.execute(select(func.count()).select_from(Spacecraft)).scalar_one()
    rows = list(
        session.execute(
            select(Spacecraft).order_by(Spacecraft.id).limit(limit).offset(offset)
        ).scalars()
    )
    latest = _latest_tles(session, [sc.id for sc in rows])
    return [SpacecraftView(sc, latest.get(sc.id)) for sc in rows], int(total)


def _latest_tles(session: Session, ids: list[int]) -> dict[int, TleRecord]:
    """The newest-epoch TLE of each spacecraft in ``ids`` (one query)."""
    if not ids:
        return {}
    rank = (
        func.row_number()
        .over(
            partition_by=TleRecord.spacecraft_id,
            order_by=(TleRecord.epoch_unix.desc(), TleRecord.id.desc()),
        )
        .label("rank")
    )
    sub = select(TleRecord.id, rank).where(TleRecord.spacecraft_id.in_(ids)).subquery()
    recs = session.execute(
        select(TleRecord).join(sub, sub.c.id == TleRecord.id).where(sub.c.rank == 1)
    ).scalars()
    return {r.spacecraft_id: r for r in recs}


def _name_taken(session: Session, name: str, exclude_id: int | None = None) -> None:
    require_name(name)
    q = select(Spacecraft.id).where(Spacecraft.name == name)
    if exclude_id is not None:
        q = q.where(Spacecraft.id != exclude_id)
    other = session.execute(q).scalar_one_or_none()
    if other is not None:
        raise DuplicateNameError(
            f"a spacecraft named {name!r} already exists (id {other})",
            extra={"spacecraft_id": other},
        )


def create(
    session: Session,
    *,
    name: str,
    norad_id: int,
    config: dict[str, Any] | None,
    tle: list[str] | None,
    default_sensor_range_nT: float | None = None,
) -> SpacecraftView:
    cfg = validate_config(config, default_sensor_range_nT=default_sensor_range_nT)
    parsed = check_tle(tle) if tle is not None else None
    _name_taken(session, name)
    sc = Spacecraft(name=name, norad_id=norad_id, config=cfg)
    session.add(sc)
    try:
        session.flush()
        rec = None
        if parsed is not None:
            rec = _tle_record(sc.id, parsed)
            session.add(rec)
        session.commit()
    except IntegrityError:
        session.rollback()
        _name_taken(session, name)
        raise
    warnings = _norad_warning(parsed, norad_id) if parsed is not None else []
    return SpacecraftView(sc, rec, warnings)


def patch(session: Session, spacecraft_id: int, changes: dict[str, Any]) -> SpacecraftView:
    """Apply a PATCH body: ``name``/``norad_id`` replace, ``config`` is a JSON merge patch,
    ``tle`` adds an element set to the history."""
    sc = get(session, spacecraft_id)
    warnings: list[str] = []
    if changes.get("name") is not None and changes["name"] != sc.name:
        _name_taken(session, changes["name"], exclude_id=sc.id)
        sc.name = changes["name"]
    if changes.get("norad_id") is not None:
        sc.norad_id = int(changes["norad_id"])
    if "config" in changes:
        # RFC 7396: a null config removes every key, i.e. resets it to the defaults
        p = changes["config"]
        merged = {} if p is None else merge_patch(sc.config, p)
        sc.config = validate_config(merged)
    parsed = None
    if changes.get("tle") is not None:
        parsed = check_tle(changes["tle"])
    sc.updated_at = utcnow()
    try:
        session.flush()
        if parsed is not None:
            _add_tle_if_new(session, sc.id, parsed)
        session.commit()
    except IntegrityError:
        session.rollback()
        if changes.get("name") is not None:
            _name_taken(session, changes["name"], exclude_id=spacecraft_id)
        raise
    if parsed is not None:
        warnings += _norad_warning(parsed, sc.norad_id)
    return SpacecraftView(sc, latest_tle(session, sc.id), warnings)


def _tle_record(spacecraft_id: int, tle: Tle) -> TleRecord:
    return TleRecord(
        spacecraft_id=spacecraft_id, epoch_unix=tle.epoch_unix, line1=tle.line1, line2=tle.line2
    )


def _find_tle(session: Session, spacecraft_id: int, tle: Tle) -> TleRecord | None:
    return session.execute(
        select(TleRecord).where(
            TleRecord.spacecraft_id == spacecraft_id,
            TleRecord.line1 == tle.line1,
            TleRecord.line2 == tle.line2,
        )
    ).scalar_one_or_none()


def _add_tle_if_new(session: Session, spacecraft_id: int, tle: Tle) -> tuple[TleRecord, bool]:
    found = _find_tle(session, spacecraft_id, tle)
    if found is not None:
        return found, False
    rec = _tle_record(spacecraft_id, tle)
    session.add(rec)
    session.flush()
    return rec, True


def add_tle(
    session: Session, spacecraft_id: int, lines: list[str]
) -> tuple[TleRecord, bool, list[str]]:
    """Add an element set to the history; an identical one already stored is returned as is.

    Returns (record, created, warnings).
    """
    sc = get(session, spacecraft_id)
    parsed = check_tle(lines)
    try:
        rec, created = _add_tle_if_new(session, sc.id, parsed)
        session.commit()
    except IntegrityError:  # a racing identical post
        session.rollback()
        found = _find_tle(session, spacecraft_id, parsed)
        if found is None:
            raise
        rec, created = found, False
    return rec, created, _norad_warning(parsed, sc.norad_id)


def list_tle_records(
    session: Session, spacecraft_id: int, *, limit: int | None = None, offset: int = 0
) -> tuple[list[TleRecord], int]:
    get(session, spacecraft_id)
    base = select(TleRecord).where(TleRecord.spacecraft_id == spacecraft_id)
    total = session.execute(select(func.count()).select_from(base.subquery())).scalar_one()
    q = base.order_by(TleRecord.epoch_unix, TleRecord.id).offset(offset)
    if limit is not None:
        q = q.limit(limit)
    return list(session.execute(q).scalars()), int(total)


def tles(session: Session, spacecraft_id: int) -> list[Tle]:
    """The whole TLE history as parsed element sets, oldest epoch first (for the estimators:
    ``calib_core.ephemeris.propagate`` picks the nearest epoch per sample)."""
    recs, _ = list_tle_records(session, spacecraft_id)
    return [parse_tle(r.line1, r.line2) for r in recs]


def config_of(session: Session, spacecraft_id: int) -> SpacecraftConfig:
    """The validated configuration of a spacecraft."""
    return SpacecraftConfig.model_validate(get(session, spacecraft_id).config)
