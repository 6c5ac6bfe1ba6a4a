"""Webhooks (admin): register a receiver for event types; deliveries are signed with the
Standard Webhooks scheme and retried through the job queue (app.services.webhooks)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, status
from pydantic import BaseModel, ConfigDict, Field

from app.api.deps import Admin, PageDep, SessionDep
from app.api.problems import problem_responses
from app.db.oploop_models import Webhook, WebhookDelivery
from app.event_types import EVENT_TYPES
from app.ids import Id
from app.services import webhooks as svc
from calib_core import unix_to_iso

router = APIRouter(prefix="/webhooks", tags=["webhooks"])

_HOOK = {
    "id": 1,
    "url": "https://ops.example/hooks/magbias",
    "events": ["bias.jump", "job.dead"],
    "active": True,
    "created_by": "bootstrap-admin",
    "created_at": "2026-03-21T08:00:00.000Z",
}
_DELIVERY = {
    "id": 9,
    "event_id": 40,
    "job_id": 77,
    "attempt": 2,
    "message_id": "msg_40_1",
    "ok": True,
    "status_code": 204,
    "error": None,
    "duration_ms": 12.5,
    "at": "2026-03-21T08:01:00.000Z",
}


def _ok(example: Any, code: int = 200) -> dict[int | str, dict[str, Any]]:
    return {code: {"content": {"application/json": {"example": example}}}}


class WebhookIn(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [{"url": "https://ops.example/hooks/magbias", "events": ["bias.jump"]}]
        },
    )
    url: str = Field(max_length=2000, description="absolute http(s) URL of the receiver")
    events: list[str] = Field(description=f"any of {list(EVENT_TYPES)}")


def _view(wh: Webhook) -> dict[str, Any]:
    return {
        "id": wh.id,
        "url": wh.url,
        "events": wh.events,
        "active": wh.active,
        "created_by": wh.created_by,
        "created_at": unix_to_iso(wh.created_at.timestamp()),
    }


def _delivery(d: WebhookDelivery) -> dict[str, Any]:
    return {
        "id": d.id,
        "event_id": d.event_id,
        "job_id": d.job_id,
        "attempt": d.attempt,
        "message_id": d.message_id,
        "ok": d.ok,
        "status_code": d.status_code,
        "error": d.error,
        "duration_ms": d.duration_ms,
        "at": unix_to_iso(d.at.timestamp()),
    }


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    summary="Register a webhook",
    description=(
        "The answer holds `secret` (`whsec_` + base64), once: verify deliveries with it "
        "(Standard Webhooks: `webhook-id`, `webhook-timestamp`, `webhook-signature` "
        "`v1,<base64 HMAC-SHA256>`). Role: admin."
    ),
    responses={
        **_ok({**_HOOK, "secret": "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw"}, 201),
        **problem_responses(401, 403, 422),
    },
)
def create_webhook(body: WebhookIn, session: SessionDep, principal: Admin) -> dict[str, Any]:
    wh = svc.create(session, url=body.url, events=body.events, created_by=principal.name)
    return {**_view(wh), "secret": wh.secret}


@router.get(
    "",
    summary="Webhooks",
    description="Never the secrets. Role: admin.",
    responses={**_ok([_HOOK]), **problem_responses(401, 403)},
)
def list_webhooks(session: SessionDep, _: Admin) -> list[dict[str, Any]]:
    return [_view(w) for w in svc.list_all(session)]


@router.delete(
    "/{webhook_id}",
    summary="Deactivate a webhook",
    description="No further deliveries; the record and its delivery log stay. Role: admin.",
    responses={**_ok({**_HOOK, "active": False}), **problem_responses(401, 403, 404)},
)
def deactivate_webhook(webhook_id: Id, session: SessionDep, _: Admin) -> dict[str, Any]:
    return _view(svc.deactivate(session, webhook_id))


@router.get(
    "/{webhook_id}/deliveries",
    summary="Delivery log of a webhook",
    description="Every attempt, newest first: status code or error, duration. Role: admin.",
    responses={**_ok([_DELIVERY]), **problem_responses(401, 403, 404)},
)
def list_deliveries(
    webhook_id: Id, session: SessionDep, page: PageDep, _: Admin
) -> list[dict[str, Any]]:
    rows = svc.deliveries(session, webhook_id, limit=page.limit, offset=page.offset)
    return [_delivery(d) for d in rows]
