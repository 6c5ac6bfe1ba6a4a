"""Webhooks: registration, signing (Standard Webhooks), delivery jobs and the delivery log.

A secret is ``whsec_`` + base64 of 32 random bytes. A delivery is a POST of the event payload
(``app.services.events.payload``) with the headers ``webhook-id`` (the same for every attempt
of one event to one webhook: the receiver's idempotency key), ``webhook-timestamp`` (Unix
seconds of the attempt) and ``webhook-signature`` (``v1,`` + base64 HMAC-SHA256 of
``{id}.{timestamp}.{body}`` keyed by the decoded secret). Each delivery is a job of kind
``webhook`` in the job queue: a failed attempt (no 2xx answer) is retried with the queue's
exponential back-off, up to ``WEBHOOK_MAX_ATTEMPTS``, and a pending delivery survives a
restart of the worker. Every attempt is logged in ``webhook_deliveries``.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import secrets
from typing import Any
from urllib.parse import urlsplit

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import queue
from app.db.jobs_models import Job
from app.db.oploop_models import Event, Webhook, WebhookDelivery
from app.db.types import utcnow
from app.errors import InvalidInputError, NotFoundError
from app.event_types import EVENT_TYPES, check_event_types
from calib_core import unix_to_iso

SECRET_PREFIX = "whsec_"
WEBHOOK_MAX_ATTEMPTS = 8
#: seconds a receiver has to answer
DELIVERY_TIMEOUT_S = 10.0


def new_secret() -> str:
    return SECRET_PREFIX + base64.b64encode(secrets.token_bytes(32)).decode("ascii")


def sign(secret: str, message_id: str, timestamp: int, body: bytes) -> str:
    """The ``webhook-signature`` header value."""
    key = base64.b64decode(secret.removeprefix(SECRET_PREFIX))
    content = f"{message_id}.{timestamp}.".encode() + body
    mac = hmac.new(key, content, hashlib.sha256).digest()
    return "v1," + base64.b64encode(mac).decode("ascii")


def payload(ev: Event) -> dict[str, Any]:
    """The Standard Webhooks payload (also the SSE ``data``): type, timestamp, data."""
    return {
        "type": ev.type,
        "timestamp": unix_to_iso(ev.created_at.timestamp()),
        "data": {**ev.data, "event_id": ev.id},
    }


def message_id(webhook_id: int, event_id: int) -> str:
    return f"msg_{event_id}_{webhook_id}"


def body_of(ev: Event) -> bytes:
    return json.dumps(payload(ev), separators=(",", ":"), sort_keys=True).encode()


def _check_url(url: str) -> str:
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise InvalidInputError(
            f"webhook url {url!r} must be an absolute http or https URL",
            errors=[{"field": "body.url", "message": "not an absolute http(s) URL"}],
        )
    return url


def create(session: Session, *, url: str, events: list[str], created_by: str) -> Webhook:
    """Register a webhook (committed); its ``secret`` is answered once by the caller."""
    try:
        types = check_event_types(events)
    except ValueError as exc:
        raise InvalidInputError(
            str(exc), errors=[{"field": "body.events", "message": str(exc)}]
        ) from None
    if not types:
        raise InvalidInputError(
            f"events must name at least one of {list(EVENT_TYPES)}",
            errors=[{"field": "body.events", "message": "empty"}],
        )
    wh = Webhook(
        url=_check_url(url),
        events=types,
        secret=new_secret(),
        active=True,
        created_by=created_by,
        created_at=utcnow(),
    )
    session.add(wh)
    session.commit()
    return wh


def get(session: Session, webhook_id: int) -> Webhook:
    wh = session.get(Webhook, webhook_id)
    if wh is None:
        raise NotFoundError(f"webhook {webhook_id} not found")
    return wh


def list_all(session: Session) -> list[Webhook]:
    return list(session.execute(select(Webhook).order_by(Webhook.id)).scalars())


def deactivate(session: Session, webhook_id: int) -> Webhook:
    """No further deliveries (pending ones fail without retry); the log is kept."""
    wh = get(session, webhook_id)
    wh.active = False
    session.commit()
    return wh


def deliveries(session: Session, webhook_id: int, *, limit: int, offset: int) -> list[Any]:
    get(session, webhook_id)
    q = (
        select(WebhookDelivery)
        .where(WebhookDelivery.webhook_id == webhook_id)
        .order_by(WebhookDelivery.id.desc())
        .limit(limit)
        .offset(offset)
    )
    return list(session.execute(q).scalars())


def enqueue_deliveries(session: Session, ev: Event) -> list[Job]:
    """One ``webhook`` job per active webhook subscribed to the event's type (not
    committed)."""
    t = utcnow()
    jobs = []
    for wh in session.execute(select(Webhook).where(Webhook.active.is_(True))).scalars():
        if ev.type not in wh.events:
            continue
        job = Job(
            kind="webhook",
            spacecraft_id=ev.spacecraft_id,
            status="queued",
            params={"webhook_id": wh.id, "event_id": ev.id, "type": ev.type},
            attempts=0,
            max_attempts=WEBHOOK_MAX_ATTEMPTS,
            scheduled_at=t,
            created_at=t,
        )
        session.add(job)
        jobs.append(job)
    if jobs:
        session.flush()
        queue.ENQUEUED.set()
    return jobs
