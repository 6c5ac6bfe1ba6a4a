"""Spacecraft registry and TLE history."""

from __future__ import annotations

import copy
from collections.abc import Collection
from dataclasses import dataclass, field, replace
from typing import Any

from pydantic import ValidationError
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.db.models import Spacecraft, TleRecord
from app.db.types import utcnow
from app.errors import DuplicateNameError, InvalidInputError, InvalidTleError, NotFoundError
from app.spacecraft_config import SpacecraftConfig
from app.text_rules import require_name
from calib_core import Tle, TleError, parse_tle

from . import orbits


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


def list_views(
    session: Session, *, limit: int, offset: int, only: Collection[int] | None = None
) -> tuple[list[SpacecraftView], int]:
    """``only``: just these ids (a key limited to some spacecraft)."""
    q = select(Spacecraft)
    if only is not None:
        q = q.where(Spacecraft.id.in_(list(only)))
    total = session.execute(select(func.count()).select_from(q.subquery())).scalar_one()
    rows = list(session.execute(q.order_by(Spacecraft.id).limit(limit).offset(offset)).scalars())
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
    element_sets: list[Tle] | None = None,
) -> SpacecraftView:
    """Register a spacecraft; ``tle`` (two lines) or ``element_sets`` (e.g. OMM records) start
    its history."""
    cfg = validate_config(config, default_sensor_range_nT=default_sensor_range_nT)
    sets = list(element_sets or [])
    if tle is not None:
        sets.append(check_tle(tle))
    _name_taken(session, name)
    sc = Spacecraft(name=name, norad_id=norad_id, config=cfg)
    session.add(sc)
    try:
        session.flush()
        for el in sets:
            _add_tle_if_new(session, sc.id, el)
        session.commit()
    except IntegrityError:
        session.rollback()
        _name_taken(session, name)
        raise
    warnings = [w for el in sets for w in _norad_warning(el, norad_id)]
    return SpacecraftView(sc, latest_tle(session, sc.id) if sets else None, warnings)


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


def _add_tle_if_new(session: Session, spacecraft_id: int, tle: Tle) -> tuple[TleRecord, bool]:
    found = orbits.find_record(session, spacecraft_id, tle)
    if found is not None:
        return found, False
    rec = orbits.new_record(spacecraft_id, tle)
    session.add(rec)
    session.flush()
    return rec, True


def add_tle(
    session: Session, spacecraft_id: int, lines: list[str]
) -> tuple[TleRecord, bool, list[str]]:
    """Add an element set to the history; an identical one already stored is returned as is.

    Returns (record, created, warnings).
    """
    ((rec, created),), warnings = add_element_sets(session, spacecraft_id, [check_tle(lines)])
    return rec, created, warnings


def add_element_sets(
    session: Session, spacecraft_id: int, sets: list[Tle]
) -> tuple[list[tuple[TleRecord, bool]], list[str]]:
    """Add parsed element sets (TLE or OMM) in one transaction; ([(record, created)], warnings)."""
    sc = get(session, spacecraft_id)
    try:
        out = [_add_tle_if_new(session, sc.id, el) for el in sets]
        session.commit()
    except IntegrityError:  # a racing identical post
        session.rollback()
        found = [orbits.find_record(session, spacecraft_id, el) for el in sets]
        if any(f is None for f in found):
            raise
        out = [(f, False) for f in found if f is not None]
    return out, [w for el in sets for w in _norad_warning(el, sc.norad_id)]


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
    ``calib_core.ephemeris.propagate`` picks the nearest epoch per sample), each labelled
    ``tle:<id>`` or ``omm:<id>`` (its record) for the results' ``ephemeris_sources``."""
    recs, _ = list_tle_records(session, spacecraft_id)
    return [replace(orbits.element_set(r), source=f"{r.kind}:{r.id}") for r in recs]


def config_of(session: Session, spacecraft_id: int) -> SpacecraftConfig:
    """The validated configuration of a spacecraft."""
    return SpacecraftConfig.model_validate(get(session, spacecraft_id).config)
