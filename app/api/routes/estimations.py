"""Estimation jobs of a spacecraft (docs/http.md: ``POST /spacecraft/{id}/estimations``)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Response, status
from pydantic import BaseModel, ConfigDict, Field

from app.api.deps import Operator, SessionDep, SettingsDep, rate_limited
from app.api.params import UnixSeconds, parse_time
from app.api.problems import problem_responses
from app.ids import Id
from app.services import estimates as svc

#: ISO 8601 text or Unix seconds in the accepted range (app.api.params.parse_time decides)
TimeValue = Annotated[str, Field(min_length=1, max_length=64)] | UnixSeconds

router = APIRouter(prefix="/spacecraft/{spacecraft_id}/estimations", tags=["estimations"])


class EstimationRequest(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        populate_by_name=True,
        json_schema_extra={
            "examples": [
                {
                    "method": "orbit_geometry",
                    "from": "2026-03-20T00:00:00Z",
                    "to": "2026-03-21T00:00:00Z",
                    "config": {"estimation": {"orbit_geometry": {"reference_mean": "igrf"}}},
                }
            ]
        },
    )

    method: Literal["orbit_geometry", "twostep", "attitude_ls", "all"] | None = Field(
        None,
        description="estimator; default the spacecraft configuration's; 'all' runs every "
        "applicable method and stores each estimate",
    )
    from_: TimeValue | None = Field(
        None, alias="from", description="ISO 8601 or Unix seconds; default to - lookback_days"
    )
    to: TimeValue | None = Field(
        None, description="ISO 8601 or Unix seconds; default the end of the newest stored pass"
    )
    config: dict[str, Any] | None = Field(
        None,
        description="partial configuration merged (RFC 7396) over the stored one, "
        "for this estimation only",
    )


class JobAccepted(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"job_id": 7, "status": "queued"}]})

    job_id: int
    status: str = "queued"


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=JobAccepted,
    summary="Start an estimation",
    description=(
        "Enqueues a background estimation over [from, to] and answers 202 with the job id "
        "(`Location: /api/v1/jobs/{job_id}`); follow it with `GET /jobs/{job_id}`. `config` "
        "is merged (RFC 7396) over the stored configuration and validated (422 naming the "
        "field). Role: operator."
    ),
    responses=problem_responses(401, 403, 404, 422, 429),
)
def start_estimation(
    spacecraft_id: Id,
    body: EstimationRequest,
    response: Response,
    session: SessionDep,
    settings: SettingsDep,
    _: Operator,
    __: Annotated[None, Depends(rate_limited("estimation"))],
) -> JobAccepted:
    t0 = parse_time(body.from_, "from", location="body")
    t1 = parse_time(body.to, "to", location="body")
    job = svc.submit_estimation(
        session,
        spacecraft_id,
        method=body.method,
        from_unix=t0,
        to_unix=t1,
        config_patch=body.config,
        max_attempts=settings.job_max_attempts,
    )
    response.headers["Location"] = f"/api/v1/jobs/{job.id}"
    return JobAccepted(job_id=job.id)
