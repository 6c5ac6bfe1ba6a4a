"""CCSDS OEM ephemerides of a spacecraft (docs/http.md, "HTTP (added)")."""

from __future__ import annotations

import datetime as dt

from fastapi import APIRouter, Request, Response, status
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict, Field

from app.api.deps import Operator, PageDep, SessionDep, Viewer
from app.api.orbit_body import MAX_ORBIT_BODY_BYTES, UnsupportedMediaError
from app.api.problems import problem_responses
from app.db.ephemeris_models import EphemerisRecord
from app.errors import InvalidInputError
from app.ids import Id
from app.services import ephemerides as svc
from app.services import spacecraft as sc_svc
from calib_core import unix_to_iso

router = APIRouter(prefix="/spacecraft", tags=["ephemerides"])

_KVN_EXAMPLE = (
    "CCSDS_OEM_VERS = 2.0\nCREATION_DATE = 2026-03-20T00:00:00\nORIGINATOR = FDS\n\n"
    "META_START\nOBJECT_NAME = SAT-1\nOBJECT_ID = 2026-001A\nCENTER_NAME = EARTH\n"
    "REF_FRAME = EME2000\nTIME_SYSTEM = UTC\nSTART_TIME = 2026-03-20T00:00:00\n"
    "STOP_TIME = 2026-03-21T00:00:00\nINTERPOLATION = LAGRANGE\nINTERPOLATION_DEGREE = 7\n"
    "META_STOP\n\n2026-03-20T00:00:00 2789.6 -280.0 -6354.1 -6.44 -3.57 -2.67\n..."
)


class EphemerisOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": 4,
                    "start": "2026-03-20T00:00:00.000Z",
                    "end": "2026-03-21T00:00:00.000Z",
                    "frame": "EME2000",
                    "spacecraft_id": 1,
                    "object_name": "SAT-1",
                    "segments": 1,
                    "states": 1441,
                    "source": "oem:4",
                    "created_at": "2026-03-20T08:00:00.000Z",
                }
            ]
        }
    )

    id: int
    start: str = Field(description="first time served (ISO UTC)")
    end: str = Field(description="last time served (ISO UTC)")
    frame: str = Field(description="REF_FRAME as the file gives it")
    spacecraft_id: int
    object_name: str
    segments: int
    states: int
    source: str = Field(description="how results name it in ephemeris_sources")
    created_at: str

    @staticmethod
    def of(r: EphemerisRecord) -> EphemerisOut:
        return EphemerisOut(
            id=r.id,
            start=unix_to_iso(r.start_unix),
            end=unix_to_iso(r.end_unix),
            frame=r.frame,
            spacecraft_id=r.spacecraft_id,
            object_name=r.object_name,
            segments=r.segments,
            states=r.states,
            source=svc.source_label(r.id),
            created_at=r.created_at.astimezone(dt.UTC)
            .isoformat(timespec="milliseconds")
            .replace("+00:00", "Z"),
        )


async def _oem_text(request: Request) -> str:
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype not in svc.OEM_CONTENT_TYPES:
        raise UnsupportedMediaError(
            f"content type {ctype or 'none'!r}: send the OEM as text/plain (KVN) or application/xml"
        )
    raw = await request.body()
    if len(raw) > MAX_ORBIT_BODY_BYTES:
        raise InvalidInputError(
            "the body is too large for an ephemeris",
            errors=[{"field": "body", "message": f"more than {MAX_ORBIT_BODY_BYTES} bytes"}],
        )
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InvalidInputError(
            "the body is not UTF-8", errors=[{"field": "body", "message": "not UTF-8"}]
        ) from None


@router.post(
    "/{spacecraft_id}/ephemerides",
    status_code=status.HTTP_201_CREATED,
    response_model=EphemerisOut,
    summary="Add a CCSDS OEM ephemeris",
    description=(
        "A CCSDS OEM 2.0 as KVN (`text/plain`) or XML (`application/xml`): CENTER_NAME EARTH, "
        "REF_FRAME EME2000, GCRF, TEME or ITRF, TIME_SYSTEM UTC, TAI, TT or GPS, INTERPOLATION "
        "LAGRANGE or HERMITE. Estimations use it, interpolated as it declares, for every "
        "sample it covers that has no x..vz columns (in preference to the TLE). A malformed "
        "message answers 422 naming the line and keyword. Role: operator."
    ),
    responses=problem_responses(401, 403, 404, 415, 422),
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "text/plain": {
                    "schema": {"type": "string", "description": "CCSDS OEM (KVN)"},
                    "example": _KVN_EXAMPLE,
                },
                "application/xml": {
                    "schema": {"type": "string", "description": "CCSDS OEM (NDM/XML)"},
                    "example": "<oem id='CCSDS_OEM_VERS' version='2.0'><header>...</header>"
                    "<body><segment><metadata>...</metadata><data><stateVector>..."
                    "</stateVector></data></segment></body></oem>",
                },
            },
        }
    },
)
async def add_ephemeris(
    spacecraft_id: Id, request: Request, session: SessionDep, _: Operator
) -> EphemerisOut:
    await run_in_threadpool(sc_svc.get, session, spacecraft_id)  # 404 before the body's 415/422
    text = await _oem_text(request)
    rec = await run_in_threadpool(svc.add, session, spacecraft_id, text)
    return EphemerisOut.of(rec)


@router.get(
    "/{spacecraft_id}/ephemerides",
    response_model=list[EphemerisOut],
    summary="OEM ephemerides",
    description="Earliest span first; total in `X-Total-Count`. Role: viewer.",
    responses=problem_responses(401, 404, 422),
)
def list_ephemerides(
    spacecraft_id: Id, session: SessionDep, page: PageDep, response: Response, _: Viewer
) -> list[EphemerisOut]:
    recs, total = svc.list_records(session, spacecraft_id, limit=page.limit, offset=page.offset)
    response.headers["X-Total-Count"] = str(total)
    return [EphemerisOut.of(r) for r in recs]
