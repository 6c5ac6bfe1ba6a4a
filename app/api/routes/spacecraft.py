"""Spacecraft registry and TLE history (interfaces.md, "HTTP API")."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Response, status

from app.api.deps import Admin, Id, Operator, PageDep, SessionDep, SettingsDep, Viewer
from app.api.problems import problem_responses
from app.api.schemas import (
    SpacecraftCreate,
    SpacecraftOut,
    SpacecraftPatch,
    TleIn,
    TleOut,
)
from app.services import spacecraft as svc

router = APIRouter(prefix="/spacecraft", tags=["spacecraft"])


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=SpacecraftOut,
    summary="Register a spacecraft",
    description=(
        "Name must be unique (409). `config` is validated and stored with every default filled "
        "(422 naming the field). An optional `tle` starts the TLE history; a TLE whose "
        "catalogue number differs from `norad_id` is accepted with a warning. Role: admin."
    ),
    responses=problem_responses(401, 403, 409, 422),
)
def create_spacecraft(
    body: SpacecraftCreate, session: SessionDep, settings: SettingsDep, _: Admin
) -> SpacecraftOut:
    v = svc.create(
        session,
        name=body.name,
        norad_id=body.norad_id,
        config=body.config,
        tle=body.tle,
        default_sensor_range_nT=settings.sensor_range_nT,
    )
    return SpacecraftOut.of(v)


@router.get(
    "",
    response_model=list[SpacecraftOut],
    summary="List spacecraft",
    description="A bare JSON list, ordered by id; the total is in `X-Total-Count`. Role: viewer.",
    responses=problem_responses(401, 422),
)
def list_spacecraft(
    session: SessionDep, page: PageDep, response: Response, _: Viewer
) -> list[SpacecraftOut]:
    views, total = svc.list_views(session, limit=page.limit, offset=page.offset)
    response.headers["X-Total-Count"] = str(total)
    return [SpacecraftOut.of(v) for v in views]


@router.get(
    "/{spacecraft_id}",
    response_model=SpacecraftOut,
    summary="Get a spacecraft",
    description="With its configuration and the TLE of newest epoch. Role: viewer.",
    responses=problem_responses(401, 404),
)
def get_spacecraft(spacecraft_id: Id, session: SessionDep, _: Viewer) -> SpacecraftOut:
    return SpacecraftOut.of(svc.view(session, spacecraft_id))


_PATCH_BODY: Any = Body(
    openapi_examples={
        "config": {
            "summary": "change part of the configuration",
            "value": {"config": {"estimation": {"per_mode": True}}},
        },
        "rename": {"summary": "rename", "value": {"name": "KOMPSAT-2"}},
        "reset": {
            "summary": "remove a key (back to its default)",
            "value": {"config": {"sensor_range_nT": None}},
        },
    }
)


@router.patch(
    "/{spacecraft_id}",
    response_model=SpacecraftOut,
    summary="Change a spacecraft",
    description=(
        "JSON merge patch (RFC 7396; `application/json` or `application/merge-patch+json`): "
        "`name` and `norad_id` replace, `config` merges (`null` removes a key, so its default "
        "applies again), `tle` adds an element set to the history. Role: admin."
    ),
    responses=problem_responses(401, 403, 404, 409, 422),
    openapi_extra={
        "requestBody": {
            "content": {
                "application/merge-patch+json": {
                    "schema": {"$ref": "#/components/schemas/SpacecraftPatch"},
                    "example": {"config": {"estimation": {"per_mode": True}}},
                }
            }
        }
    },
)
def patch_spacecraft(
    spacecraft_id: Id, session: SessionDep, _: Admin, body: SpacecraftPatch = _PATCH_BODY
) -> SpacecraftOut:
    changes = body.model_dump(exclude_unset=True)
    return SpacecraftOut.of(svc.patch(session, spacecraft_id, changes))


@router.post(
    "/{spacecraft_id}/tles",
    status_code=status.HTTP_201_CREATED,
    response_model=TleOut,
    summary="Add a TLE to the history",
    description=(
        "Checked with sgp4 (422 on a malformed TLE or a bad checksum). Every TLE is kept; "
        "posting one already stored answers 200 with the stored record. Role: operator."
    ),
    responses={
        200: {"description": "identical TLE already stored", "model": TleOut},
        **problem_responses(401, 403, 404, 422),
    },
)
def add_tle(
    spacecraft_id: Id, body: TleIn, session: SessionDep, response: Response, _: Operator
) -> TleOut:
    rec, created, warnings = svc.add_tle(session, spacecraft_id, body.tle)
    if not created:
        response.status_code = status.HTTP_200_OK
    return TleOut.of(rec, warnings)


@router.get(
    "/{spacecraft_id}/tles",
    response_model=list[TleOut],
    summary="TLE history",
    description="Oldest epoch first; total in `X-Total-Count`. Role: viewer.",
    responses=problem_responses(401, 404, 422),
)
def list_tles(
    spacecraft_id: Id, session: SessionDep, page: PageDep, response: Response, _: Viewer
) -> list[TleOut]:
    recs, total = svc.list_tle_records(session, spacecraft_id, limit=page.limit, offset=page.offset)
    response.headers["X-Total-Count"] = str(total)
    return [TleOut.of(r) for r in recs]
