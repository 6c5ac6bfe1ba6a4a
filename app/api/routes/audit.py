"""The audit log (admin): who did what, when and from where: every write."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Response

from app.api.deps import Admin, PageDep, SessionDep
from app.api.params import parse_time
from app.api.problems import problem_responses
from app.ids import id_query
from app.services import audit as svc

router = APIRouter(prefix="/audit", tags=["audit"])

_ENTRY = {
    "id": 41,
    "at": "2026-03-21T09:10:00.000Z",
    "key": {"id": 2, "name": "ops", "role": "operator"},
    "action": "uplink.record",
    "method": "POST",
    "route": "/api/v1/spacecraft/{spacecraft_id}/bias/approvals/{approval_id}/uplink",
    "status": 200,
    "spacecraft_id": 1,
    "target": {"spacecraft_id": 1, "approval_id": 3, "id": 3, "estimate_id": 12},
    "client": "10.0.0.7",
    "request_id": "3f2a9c",
}


@router.get(
    "",
    summary="Audit log",
    description=(
        "Successful writes with from <= at <= to (ISO 8601 or Unix s), newest first, "
        "optionally of one key, spacecraft or action (`pass.upload`, `approval.create`, ...); "
        "total in `X-Total-Count`. Never holds a key or a secret. Role: admin."
    ),
    responses={
        200: {"content": {"application/json": {"example": [_ENTRY]}}},
        **problem_responses(401, 403, 422),
    },
)
def list_audit(
    session: SessionDep,
    page: PageDep,
    response: Response,
    _: Admin,
    from_: Annotated[str | None, Query(alias="from", description="ISO 8601 or Unix s")] = None,
    to: Annotated[str | None, Query(description="ISO 8601 or Unix seconds")] = None,
    key_id: Annotated[int | None, id_query("only this key")] = None,
    spacecraft_id: Annotated[int | None, id_query("only this spacecraft")] = None,
    action: Annotated[str | None, Query(description="only this action")] = None,
) -> list[dict[str, Any]]:
    rows, total = svc.query(
        session,
        from_unix=parse_time(from_, "from"),
        to_unix=parse_time(to, "to"),
        key_id=key_id,
        spacecraft_id=spacecraft_id,
        action=action,
        limit=page.limit,
        offset=page.offset,
    )
    response.headers["X-Total-Count"] = str(total)
    return [svc.view(e) for e in rows]
