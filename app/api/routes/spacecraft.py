"""Spacecraft registry and TLE history (docs/http.md, "HTTP API")."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Depends, Query, Response, status
from pydantic import BaseModel

from app.api.deps import Admin, Operator, PageDep, SessionDep, SettingsDep, Viewer
from app.api.orbit_body import OrbitBody, orbit_body, validated
from app.api.problems import problem_responses
from app.api.schemas import (
    SpacecraftCreate,
    SpacecraftOut,
    SpacecraftPatch,
    TleIn,
    TleOut,
)
from app.errors import InvalidInputError
from app.ids import Id
from app.services import orbits, scopes
from app.services import spacecraft as svc
from calib_core import Tle

router = APIRouter(prefix="/spacecraft", tags=["spacecraft"])


_TLE_OUT_EXAMPLE = TleOut.model_json_schema()["examples"][0]


def _orbit_body_doc(model: type[BaseModel]) -> dict[str, Any]:
    """The request body of the routes that also take a raw OMM (read by ``orbit_body``)."""
    schema = model.model_json_schema()
    example = schema.get("examples", [{}])[0]
    return {
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": schema, "example": example},
                "application/xml": {
                    "schema": {"type": "string", "description": "CCSDS OMM (NDM/XML)"},
                    "example": "<ndm><omm>...<segment><metadata>...</metadata><data>"
                    "<meanElements>...</meanElements><tleParameters>...</tleParameters>"
                    "</data></segment>...</omm></ndm>",
                },
                "text/plain": {
                    "schema": {"type": "string", "description": "CCSDS OMM (KVN)"},
                    "example": "CCSDS_OMM_VERS = 2.0\nOBJECT_NAME = ISS (ZARYA)\n...",
                },
            },
        }
    }


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=SpacecraftOut,
    summary="Register a spacecraft",
    description=(
        "Name must be unique (409). `config` is validated and stored with every default filled "
        "(422 naming the field). An optional `tle` starts the TLE history; a TLE whose "
        "catalogue number differs from `norad_id` is accepted with a warning. Instead of "
        "`tle`, `omm` gives CCSDS OMM records (CelesTrak GP JSON: an object or a list); a raw "
        "OMM body (`application/xml`, or KVN as `text/plain`) registers the spacecraft under "
        "its `OBJECT_NAME` (or `?name=`) and `NORAD_CAT_ID`. Role: admin."
    ),
    responses=problem_responses(401, 403, 409, 415, 422),
    openapi_extra=_orbit_body_doc(SpacecraftCreate),
)
def create_spacecraft(
    session: SessionDep,
    settings: SettingsDep,
    _: Admin,
    raw: OrbitBody = Depends(orbit_body),
    name: str | None = Query(None, min_length=1, max_length=200, description="raw OMM only"),
) -> SpacecraftOut:
    sets: list[Tle]
    if raw.json is not None:
        body = validated(SpacecraftCreate, raw.json)
        sets = list(orbits.omm_from_json(body.omm)) if body.omm is not None else []
        sc_name, norad_id, config, tle = body.name, body.norad_id, body.config, body.tle
    else:
        assert raw.omm is not None
        sets = list(raw.omm)
        sc_name = name or sets[0].name or ""
        if not sc_name:
            raise InvalidInputError(
                "the OMM has no OBJECT_NAME: give ?name=",
                errors=[{"field": "body.OBJECT_NAME", "message": "missing"}],
            )
        norad_id, config, tle = sets[0].norad_id, None, None
    v = svc.create(
        session,
        name=sc_name,
        norad_id=norad_id,
        config=config,
        tle=tle,
        default_sensor_range_nT=settings.sensor_range_nT,
        element_sets=sets,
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
    session: SessionDep, page: PageDep, response: Response, principal: Viewer
) -> list[SpacecraftOut]:
    views, total = svc.list_views(
        session, limit=page.limit, offset=page.offset, only=scopes.limit(principal)
    )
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
    summary="Add a TLE or OMM to the history",
    description=(
        "Checked with sgp4 (422 on a malformed TLE or a bad checksum). Every TLE is kept; "
        'posting one already stored answers 200 with the stored record. `{"omm": ...}` '
        "(CelesTrak GP JSON) or a raw OMM body (`application/xml`, KVN as `text/plain`) adds "
        "OMM element sets; a list or a multi-record OMM answers a list. Role: operator."
    ),
    response_model=TleOut | list[TleOut],
    responses={
        201: {
            "description": "the element set added (a list for a list or multi-record OMM)",
            "content": {"application/json": {"example": _TLE_OUT_EXAMPLE}},
        },
        200: {"description": "identical element set(s) already stored", "model": TleOut},
        **problem_responses(401, 403, 404, 415, 422),
    },
    openapi_extra=_orbit_body_doc(TleIn),
)
def add_tle(
    spacecraft_id: Id,
    session: SessionDep,
    response: Response,
    _: Operator,
    raw: OrbitBody = Depends(orbit_body),
) -> TleOut | list[TleOut]:
    many = True
    if raw.json is not None:
        body = validated(TleIn, raw.json)
        if (body.tle is None) == (body.omm is None):
            raise InvalidInputError(
                "give exactly one of tle and omm",
                errors=[{"field": "tle", "message": "give exactly one of tle and omm"}],
            )
        if body.tle is not None:
            rec, created, warnings = svc.add_tle(session, spacecraft_id, body.tle)
            if not created:
                response.status_code = status.HTTP_200_OK
            return TleOut.of(rec, warnings)
        many = isinstance(body.omm, list)
        sets: list[Tle] = list(orbits.omm_from_json(body.omm))
    else:
        assert raw.omm is not None
        sets = list(raw.omm)
        many = len(sets) > 1
    added, warnings = svc.add_element_sets(session, spacecraft_id, sets)
    if not any(created for _, created in added):
        response.status_code = status.HTTP_200_OK
    out = [TleOut.of(rec, warnings) for rec, _ in added]
    return out if many else out[0]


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
