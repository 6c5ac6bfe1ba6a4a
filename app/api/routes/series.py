"""Decimated series (docs/http.md: ``GET /spacecraft/{id}/series``)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Response
from pydantic import TypeAdapter

from app.api.deps import SessionDep, SessionFactoryDep, Viewer
from app.api.params import parse_time
from app.api.problems import problem_responses
from app.ids import Id
from app.services import series as svc

router = APIRouter(prefix="/spacecraft/{spacecraft_id}/series", tags=["corrected"])

#: the body serialised in one step (pydantic-core) instead of encoded then dumped: a thousand
#: buckets of nested statistics take a few ms instead of tens
_BODY = TypeAdapter(dict[str, Any])

_EXAMPLE = {
    "spacecraft_id": 1,
    "quantity": "corrected",
    "from": "2026-03-20T00:00:00.000Z",
    "to": "2026-03-21T00:00:00.000Z",
    "bucket_s": 86.4,
    "frame": "magnetometer",
    "unit": "nT",
    "estimate_ids": [12],
    "buckets": [
        {
            "start": "2026-03-20T00:00:00.000Z",
            "end": "2026-03-20T00:01:26.400Z",
            "count": 9,
            "x": {"min": -13310.52, "max": -13050.113, "mean": -13180.2, "rms": 13180.3},
            "y": {"min": 3038.118, "max": 3040.87, "mean": 3039.4, "rms": 3039.4},
            "z": {"min": 24290.007, "max": 24401.402, "mean": 24345.9, "rms": 24345.9},
        },
        {
            "start": "2026-03-20T00:01:26.400Z",
            "end": "2026-03-20T00:02:52.800Z",
            "count": 0,
            "x": {"min": None, "max": None, "mean": None, "rms": None},
            "y": {"min": None, "max": None, "mean": None, "rms": None},
            "z": {"min": None, "max": None, "mean": None, "rms": None},
        },
    ],
}


@router.get(
    "",
    summary="Decimated series: min, max, mean per time bucket",
    description=(
        "[from, to] (default: the span of the stored passes) cut into `buckets` equal time "
        "buckets (1-10000, default 1000); per bucket `start`, `end`, `count` and per axis "
        "`min`, `max`, `mean`, `rms` of `quantity`: `raw`, `corrected` (raw - Delta(t), as "
        "`/corrected`) or `residual` (corrected - IGRF-14 in the magnetometer frame; needs "
        "qw..qz in every pass and an ephemeris: x..vz columns or a TLE, else 422). A bucket "
        "without samples has count 0 and null statistics (a gap). Role: viewer."
    ),
    responses={
        200: {"content": {"application/json": {"example": _EXAMPLE}}},
        **problem_responses(401, 404, 422),
    },
)
def get_series(
    spacecraft_id: Id,
    session: SessionDep,
    factory: SessionFactoryDep,
    _: Viewer,
    quantity: Annotated[
        Literal["raw", "corrected", "residual"], Query(description="raw, corrected or residual")
    ] = "corrected",
    from_: Annotated[str | None, Query(alias="from", description="ISO 8601 or Unix s")] = None,
    to: Annotated[str | None, Query(description="ISO 8601 or Unix seconds")] = None,
    buckets: Annotated[int, Query(ge=1, le=svc.MAX_BUCKETS, description="bucket count")] = 1000,
) -> Response:
    body = svc.series(
        session,
        factory,
        spacecraft_id,
        quantity,
        parse_time(from_, "from"),
        parse_time(to, "to"),
        buckets,
    )
    return Response(_BODY.dump_json(body), media_type="application/json")
