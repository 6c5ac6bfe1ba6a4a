"""Geomagnetic indices (Kp, Dst) for quiet-time selection, stored once for the whole fleet."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query, Request
from starlette.concurrency import run_in_threadpool

from app.api.deps import Operator, SessionDep, SettingsDep, Viewer
from app.api.params import parse_time
from app.api.problems import problem_responses
from app.api.routes.passes import read_body
from app.services import indices as svc

router = APIRouter(prefix="/indices", tags=["indices"])

Kind = Annotated[Literal["kp", "dst"], Path(description="kp (3-hourly) or dst (hourly, nT)")]
_CSV = "time,value\n2026-03-20T00:00:00Z,2+\n2026-03-20T03:00:00Z,1o\n"
_UPLOADED = {
    "kind": "kp",
    "from": "2026-03-20T00:00:00.000Z",
    "to": "2026-03-20T03:00:00.000Z",
    "values": 2,
    "replaced": 0,
    "format": "csv",
}


@router.put(
    "/{kind}",
    summary="Upload an index series",
    description=(
        "Body (`text/csv` or `text/plain`): CSV `time,value` (time = start of the interval the "
        "value holds for: Kp 3 h, Dst 1 h), the GFZ Kp text file or the Kyoto WDC Dst format. "
        "Every stored value of the kind between the first and the last uploaded time is "
        "replaced (a repeated upload changes nothing). An invalid row answers 422 naming the "
        "row and field, and nothing is stored. Role: operator."
    ),
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"text/csv": {"schema": {"type": "string"}, "example": _CSV}},
        }
    },
    responses={
        200: {"content": {"application/json": {"example": _UPLOADED}}},
        **problem_responses(401, 403, 413, 422),
    },
)
async def put_indices(
    kind: Kind, request: Request, session: SessionDep, settings: SettingsDep, _: Operator
) -> dict[str, Any]:
    body = await read_body(request, settings.max_upload_bytes)
    parsed = await run_in_threadpool(svc.parse_upload, kind, body)
    return await run_in_threadpool(svc.replace_span, session, parsed)


@router.get(
    "/{kind}",
    summary="List index values",
    description="Stored values with from <= time <= to (ISO 8601 or Unix s), oldest first. "
    "Role: viewer.",
    responses={
        200: {
            "content": {
                "application/json": {
                    "example": [{"time": "2026-03-20T00:00:00.000Z", "value": 2.333}]
                }
            }
        },
        **problem_responses(401, 422),
    },
)
def list_indices(
    kind: Kind,
    session: SessionDep,
    _: Viewer,
    from_: Annotated[str | None, Query(alias="from", description="ISO 8601 or Unix s")] = None,
    to: Annotated[str | None, Query(description="ISO 8601 or Unix seconds")] = None,
) -> list[dict[str, Any]]:
    return svc.list_values(session, kind, parse_time(from_, "from"), parse_time(to, "to"))
