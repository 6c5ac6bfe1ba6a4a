"""The ``webhook`` job kind: deliver one event to one webhook (app.services.webhooks).

Every attempt is logged; an answer other than 2xx, or no answer, fails the attempt (the queue
retries it with back-off). A webhook removed or deactivated meanwhile fails the job at once.
"""

from __future__ import annotations

import time
from typing import Any

import httpx
from sqlalchemy.orm import Session

from app.db.oploop_models import Event, Webhook, WebhookDelivery
from app.db.session import write_session
from app.db.types import utcnow
from app.services import webhooks as wh_svc

from .tasks import JobInputError, StoreFn, TaskContext


class DeliveryError(Exception):
    """The receiver did not accept the delivery (retryable)."""


def run_webhook(ctx: TaskContext) -> StoreFn:
    job = ctx.job
    try:
        webhook_id, event_id = int(job.params["webhook_id"]), int(job.params["event_id"])
    except (KeyError, TypeError, ValueError):
        raise JobInputError("a webhook job needs webhook_id and event_id") from None
    with ctx.factory() as s:
        wh = s.get(Webhook, webhook_id)
        ev = s.get(Event, event_id)
        if wh is None or not wh.active:
            raise JobInputError(f"webhook {webhook_id} is gone or inactive")
        if ev is None:
            raise JobInputError(f"event {event_id} is gone")
        url, secret, body = wh.url, wh.secret, wh_svc.body_of(ev)
    msg_id = wh_svc.message_id(webhook_id, event_id)
    ts = int(time.time())
    headers = {
        "content-type": "application/json",
        "user-agent": "magbias-webhooks",
        "webhook-id": msg_id,
        "webhook-timestamp": str(ts),
        "webhook-signature": wh_svc.sign(secret, msg_id, ts, body),
    }
    ctx.progress(f"delivering event {event_id} to webhook {webhook_id}")
    start = time.perf_counter()
    status: int | None = None
    error: str | None = None
    try:
        resp = httpx.post(url, content=body, headers=headers, timeout=wh_svc.DELIVERY_TIMEOUT_S)
        status = resp.status_code
        if not 200 <= status < 300:
            error = f"receiver answered {status}"
    except httpx.HTTPError as exc:
        error = f"{type(exc).__name__}: {exc}"
    log: dict[str, Any] = {
        "webhook_id": webhook_id,
        "event_id": event_id,
        "job_id": job.id,
        "attempt": job.attempt,
        "message_id": msg_id,
        "ok": error is None,
        "status_code": status,
        "error": error,
        "duration_ms": round((time.perf_counter() - start) * 1000.0, 3),
    }
    with write_session(ctx.factory) as s:
        s.add(WebhookDelivery(**log, at=utcnow()))
        s.commit()
    if error is not None:
        raise DeliveryError(error)

    def store(_session: Session) -> dict[str, Any]:
        return {"webhook_id": webhook_id, "event_id": event_id, "status_code": status}

    return store
