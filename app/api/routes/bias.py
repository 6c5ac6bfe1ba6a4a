"""Current bias and bias history of a spacecraft."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request, Response

from app.api.deps import SessionDep, Viewer
from app.api.params import parse_time
from app.api.problems import problem_responses
from app.api.schemas import CurrentBias, HistoryRow
from app.ids import Id
from app.services import estimates as svc

router = APIRouter(prefix="/spacecraft/{spacecraft_id}/bias", tags=["bias"])

_HISTORY_CSV = (
    "id,job_id,method,epoch,valid_from,valid_to,bias_x_nT,bias_y_nT,bias_z_nT,"
    "sigma_x_nT,sigma_y_nT,sigma_z_nT,valid_x,valid_y,valid_z,accepted,alert\n"
    "12,7,orbit_geometry,2026-03-21T00:00:00.000Z,2026-03-20T00:00:00.000Z,"
    "2026-03-21T00:00:00.000Z,999.9,-803.3,600.3,0.2,0.8,0.3,true,true,true,true,false\n"
)


@router.get(
    "/current",
    summary="Current bias",
    description=(
        "The result fields of the latest accepted estimate (an estimate with at least one "
        "valid axis), except `bias_nT`, `sigma_nT` and `valid_axes`, which are composed per "
        "axis from the latest accepted estimate valid on that axis (by epoch); "
        "`axis_sources` names it per axis (null: no estimate determines that axis, its value "
        "is the latest estimate's, for information only). 404 when there is none. Role: viewer."
    ),
    response_model=CurrentBias,
    responses=problem_responses(401, 404),
)
def current_bias(spacecraft_id: Id, session: SessionDep, _: Viewer) -> CurrentBias:
    return CurrentBias.model_validate(svc.current_bias(session, spacecraft_id))


@router.get(
    "/history",
    summary="Bias history",
    description=(
        "Every estimate with from <= epoch <= to (ISO 8601 or Unix seconds), oldest first: "
        "id, job, method, epoch, validity, bias and sigma (nT, magnetometer frame), valid "
        "axes, accepted, alert (and what it compared). JSON list, or CSV with "
        "`Accept: text/csv` or `format=csv`. Role: viewer."
    ),
    response_model=list[HistoryRow],
    responses={
        200: {"content": {"text/csv": {"example": _HISTORY_CSV}}},
        **problem_responses(401, 404, 422),
    },
)
def bias_history(
    spacecraft_id: Id,
    request: Request,
    session: SessionDep,
    _: Viewer,
    from_: Annotated[str | None, Query(alias="from", description="ISO 8601 or Unix s")] = None,
    to: Annotated[str | None, Query(description="ISO 8601 or Unix seconds")] = None,
    method: Annotated[
        Literal["orbit_geometry", "twostep", "attitude_ls"] | None,
        Query(description="only this method"),
    ] = None,
    format: Annotated[Literal["json", "csv"] | None, Query(description="json or csv")] = None,
) -> list[HistoryRow] | Response:
    rows = svc.history(
        session,
        spacecraft_id,
        from_unix=parse_time(from_, "from"),
        to_unix=parse_time(to, "to"),
        method=method,
    )
    accept = request.headers.get("accept", "")
    if format == "csv" or (format is None and "text/csv" in accept):
        return Response(svc.history_csv(rows), media_type="text/csv")
    return [HistoryRow.model_validate(svc.estimate_summary(e)) for e in rows]
