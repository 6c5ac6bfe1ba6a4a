"""Bias approvals and the uplink (docs/http.md, contract v2): approve an estimate, render
the uplink in nT and counts, record when it was sent and when it takes effect on board."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Response, status
from pydantic import BaseModel, ConfigDict, Field

from app.api.deps import Operator, SessionDep, Viewer
from app.api.params import parse_time
from app.api.problems import problem_responses
from app.errors import InvalidInputError
from app.ids import MAX_ID, Id, id_query
from app.services import approvals as svc

router = APIRouter(prefix="/spacecraft/{spacecraft_id}/bias", tags=["approvals"])

_APPROVAL = {
    "id": 3,
    "spacecraft_id": 1,
    "estimate_id": 12,
    "bias_nT": [999.9, -803.3, 600.3],
    "sigma_nT": [0.2, 0.8, 0.3],
    "counts": [2000, -1607, 1201],
    "counts_per_nT": 2.0,
    "rounding": "half away from zero",
    "approved_by": {"key_id": 2, "name": "ops"},
    "approved_at": "2026-03-21T08:00:00.000Z",
    "uplinked": True,
    "uplinked_at": "2026-03-21T09:10:00.000Z",
    "uplinked_by": {"key_id": 2, "name": "ops"},
    "effective": "2026-03-21T10:00:00.000Z",
    "note": "CMD 4711",
}
_UPLINK = {
    **_APPROVAL,
    "approval_id": 3,
    "estimate": {
        "id": 12,
        "job_id": 7,
        "method": "orbit_geometry",
        "epoch": "2026-03-21T00:00:00.000Z",
        "valid_from": "2026-03-20T00:00:00.000Z",
        "valid_to": "2026-03-21T00:00:00.000Z",
        "valid_axes": [True, True, True],
    },
    "onboard_before_nT": [990.0, -800.0, 598.0],
    "onboard_source": {"approval_id": 2},
    "residual_nT": [9.9, -3.3, 2.3],
    "residual_counts": [20, -7, 5],
}


def _ok(example: Any, code: int = 200) -> dict[int | str, dict[str, Any]]:
    return {code: {"content": {"application/json": {"example": example}}}}


class ApprovalIn(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"estimate_id": 12}]})
    estimate_id: int = Field(ge=1, le=MAX_ID, description="the estimate to approve for uplink")


class UplinkIn(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"effective": "2026-03-21T10:00:00Z", "note": "CMD 4711"}]},
    )
    effective: str | float = Field(
        description="when the uplinked bias takes effect on board (ISO 8601 or Unix s, UTC)"
    )
    note: str | None = Field(None, max_length=500, description="e.g. the command reference")


@router.post(
    "/approvals",
    status_code=status.HTTP_201_CREATED,
    summary="Approve an estimate for uplink",
    description=(
        "Refused (422 `approval-refused`, each reason in `errors`) when an axis is not valid, "
        "a sigma exceeds `estimation.max_sigma_nT` or a component exceeds "
        "`sensor.bias_limit_nT`; 409 when the estimate is already approved. Counts are "
        "round(bias_nT * `sensor.counts_per_nT`), halves away from zero. Role: operator."
    ),
    responses={**_ok(_APPROVAL, 201), **problem_responses(401, 403, 404, 409, 422)},
)
def create_approval(
    spacecraft_id: Id, body: ApprovalIn, session: SessionDep, principal: Operator
) -> dict[str, Any]:
    ap = svc.approve(session, spacecraft_id, body.estimate_id, principal)
    return svc.view(session, ap)


@router.get(
    "/approvals",
    summary="Approvals",
    description="Newest first, uplinked or not. Role: viewer.",
    responses={**_ok([_APPROVAL]), **problem_responses(401, 404)},
)
def list_approvals(spacecraft_id: Id, session: SessionDep, _: Viewer) -> list[dict[str, Any]]:
    return [svc.view(session, a) for a in svc.list_for(session, spacecraft_id)]


@router.get(
    "/approvals/check",
    summary="Check an estimate before approving it",
    description="The reasons an approval would be refused (empty: it would be accepted).",
    responses={
        **_ok(
            {
                "estimate_id": 12,
                "approvable": False,
                "refusals": [{"field": "estimate.bias_nT.y", "message": "axis y is not valid"}],
            }
        ),
        **problem_responses(401, 404, 422),
    },
)
def check_approval(
    spacecraft_id: Id,
    session: SessionDep,
    _: Viewer,
    estimate_id: Annotated[int, id_query("the estimate")],
) -> dict[str, Any]:
    reasons = svc.check(session, spacecraft_id, estimate_id)
    return {"estimate_id": estimate_id, "approvable": not reasons, "refusals": reasons}


@router.get(
    "/approvals/{approval_id}",
    summary="An approval",
    responses={**_ok(_APPROVAL), **problem_responses(401, 404)},
)
def get_approval(
    spacecraft_id: Id, approval_id: Id, session: SessionDep, _: Viewer
) -> dict[str, Any]:
    return svc.view(session, svc.get(session, spacecraft_id, approval_id))


@router.post(
    "/approvals/{approval_id}/uplink",
    summary="Record the uplink of an approval",
    description=(
        "Marks the approval uplinked, with the time the bias takes effect on board; from then "
        "on the recorded uplinks supply the on-board bias where telemetry has no `ob_*`. 409 "
        "when already recorded. Role: operator."
    ),
    responses={**_ok(_APPROVAL), **problem_responses(401, 403, 404, 409, 422)},
)
def record_uplink(
    spacecraft_id: Id, approval_id: Id, body: UplinkIn, session: SessionDep, principal: Operator
) -> dict[str, Any]:
    t = parse_time(str(body.effective), "effective")
    if t is None:
        raise InvalidInputError(
            "effective is required", errors=[{"field": "body.effective", "message": "empty"}]
        )
    ap = svc.record_uplink(
        session, spacecraft_id, approval_id, effective_unix=t, principal=principal, note=body.note
    )
    return svc.view(session, ap)


@router.get(
    "/uplink",
    summary="The uplink of an approved bias",
    description=(
        "The approved (total) bias in nT and sensor counts (round half away from zero of "
        "bias_nT * `sensor.counts_per_nT`), with the estimate it came from, the approver and "
        "the time, the bias on board before it and the residual it removes. Default: the "
        "latest approval. JSON, or CSV (one row per axis) with `format=csv`. Role: viewer."
    ),
    responses={
        200: {
            "content": {
                "application/json": {"example": _UPLINK},
                "text/csv": {
                    "example": "approval_id,estimate_id,method,epoch,axis,bias_nT,sigma_nT,"
                    "counts,counts_per_nT,rounding,onboard_before_nT,residual_nT,approved_by,"
                    "approved_at,effective\n3,12,orbit_geometry,2026-03-21T00:00:00.000Z,x,"
                    "999.9,0.2,2000,2.0,half away from zero,990.0,9.9,ops,"
                    "2026-03-21T08:00:00.000Z,2026-03-21T10:00:00.000Z\n"
                },
            }
        },
        **problem_responses(401, 404, 422),
    },
)
def uplink(
    spacecraft_id: Id,
    session: SessionDep,
    _: Viewer,
    approval_id: Annotated[int | None, id_query("default: the latest")] = None,
    format: Annotated[Literal["json", "csv"], Query(description="json or csv")] = "json",
) -> Any:
    ap = (
        svc.latest(session, spacecraft_id)
        if approval_id is None
        else svc.get(session, spacecraft_id, approval_id)
    )
    u = svc.uplink_view(session, ap)
    if format == "csv":
        return Response(
            svc.uplink_csv(u),
            media_type="text/csv",
            headers={"Content-Disposition": f'attachment; filename="uplink-{ap.id}.csv"'},
        )
    return u
