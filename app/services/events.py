"""Events (docs/http.md, "Event types"): one table is the source of the webhook deliveries
and of the server-sent event stream, so both work across processes.

``emit`` adds the event and, in the same transaction, one ``webhook`` job per active webhook
subscribed to its type (not committed: the caller commits, so an event exists exactly when
what it reports does). A spacecraft's ``estimation.webhook_events``, when not empty, limits
the types of that spacecraft sent to webhooks; the stream always carries every type.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Collection
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.jobs_models import Estimate
from app.db.models import Spacecraft
from app.db.oploop_models import Event
from app.db.queue import ClaimedJob
from app.db.types import utcnow
from app.event_types import EVENT_TYPES
from calib_core import unix_to_iso

from . import webhooks


def emit(
    session: Session,
    type_: str,
    data: dict[str, Any],
    *,
    spacecraft_id: int | None = None,
    now: dt.datetime | None = None,
) -> Event:
    """Add an event (flushed, not committed) and enqueue its webhook deliveries."""
    if type_ not in EVENT_TYPES:
        raise ValueError(f"unknown event type {type_!r}")
    ev = Event(
        type=type_,
        spacecraft_id=spacecraft_id,
        data={**data, "spacecraft_id": spacecraft_id},
        created_at=now or utcnow(),
    )
    session.add(ev)
    session.flush()
    if _spacecraft_sends(session, spacecraft_id, type_):
        webhooks.enqueue_deliveries(session, ev)
    return ev


def _spacecraft_sends(session: Session, spacecraft_id: int | None, type_: str) -> bool:
    if spacecraft_id is None:
        return True
    sc = session.get(Spacecraft, spacecraft_id)
    wanted = ((sc.config or {}).get("estimation") or {}).get("webhook_events") if sc else None
    return not wanted or type_ in wanted


def since(
    session: Session,
    after_id: int,
    *,
    spacecraft_ids: Collection[int] | None = None,
    types: Collection[str] | None = None,
    limit: int = 500,
) -> list[Event]:
    """Events with id > after_id, oldest first (``spacecraft_ids``: only those spacecraft)."""
    q = select(Event).where(Event.id > after_id)
    if spacecraft_ids is not None:
        q = q.where(Event.spacecraft_id.in_(list(spacecraft_ids)))
    if types:
        q = q.where(Event.type.in_(list(types)))
    return list(session.execute(q.order_by(Event.id).limit(limit)).scalars())


def last_id(session: Session) -> int:
    ev = session.execute(select(Event.id).order_by(Event.id.desc()).limit(1)).scalar()
    return int(ev or 0)


def estimates_stored(session: Session, spacecraft_id: int, rows: Collection[Estimate]) -> None:
    """``estimate.accepted`` for every accepted estimate, ``bias.jump`` for a flagged one."""
    for e in rows:
        if not e.accepted:
            continue
        base = {
            "estimate_id": e.id,
            "job_id": e.job_id,
            "method": e.method,
            "epoch": unix_to_iso(e.epoch_unix),
            "bias_nT": e.bias_nT,
            "sigma_nT": e.sigma_nT,
            "valid_axes": e.valid_axes,
        }
        emit(session, "estimate.accepted", base, spacecraft_id=spacecraft_id)
        if e.alert:
            emit(
                session, "bias.jump", {**base, "alert": e.alert_detail}, spacecraft_id=spacecraft_id
            )


#: job kinds without lifecycle events: a webhook delivery reporting its own start would be
#: delivered by another webhook job, and so on
QUIET_KINDS = frozenset({"webhook"})
#: the members of a job's ``result`` repeated in ``job.succeeded``
_RESULT_SUMMARY = ("estimate_id", "estimate_ids", "alert", "onboard_source")


def _iso(t: dt.datetime | None) -> str | None:
    return None if t is None else unix_to_iso(t.timestamp())


def _job_data(
    session: Session,
    job: ClaimedJob,
    state: str,
    *,
    finished_at: dt.datetime | None = None,
) -> dict[str, Any]:
    """The payload common to the ``job.*`` events (docs/operator-loop.md, "Events")."""
    sc = session.get(Spacecraft, job.spacecraft_id) if job.spacecraft_id is not None else None
    data: dict[str, Any] = {
        "job_id": job.id,
        "kind": job.kind,
        "spacecraft_name": sc.name if sc is not None else None,
        "state": state,
        "attempt": job.attempt,
        "max_attempts": job.max_attempts,
        "method": job.params.get("method"),
        "trigger": job.params.get("trigger"),
        "created": _iso(job.created_at),
        "started": _iso(job.started_at),
        "finished": _iso(finished_at),
        "duration_s": None,
    }
    if finished_at is not None and job.started_at is not None:
        data["duration_s"] = round((finished_at - job.started_at).total_seconds(), 3)
    return data


def job_started(session: Session, job: ClaimedJob) -> None:
    """``job.started``, in the transaction that claims the job (:func:`app.db.queue.claim`)."""
    if job.kind in QUIET_KINDS:
        return
    data = _job_data(session, job, "running")
    emit(session, "job.started", data, spacecraft_id=job.spacecraft_id)


def job_succeeded(
    session: Session, job: ClaimedJob, result: dict[str, Any], finished_at: dt.datetime
) -> None:
    """``job.succeeded``, in the transaction that completes the job (with what it stored)."""
    if job.kind in QUIET_KINDS:
        return
    data = _job_data(session, job, "succeeded", finished_at=finished_at)
    data["result"] = {k: result[k] for k in _RESULT_SUMMARY if k in (result or {})}
    emit(session, "job.succeeded", data, spacecraft_id=job.spacecraft_id)


def job_ended_badly(
    session: Session, job: ClaimedJob, state: str, error: str, finished_at: dt.datetime
) -> None:
    """``job.failed`` / ``job.dead``, in the transaction that records the job's end
    (:func:`app.db.queue.fail`). Not for webhook deliveries: a receiver that is down would
    otherwise be sent the news of its own failures."""
    if job.kind in QUIET_KINDS or state not in ("failed", "dead"):
        return
    data = _job_data(session, job, state, finished_at=finished_at)
    emit(session, f"job.{state}", {**data, "error": error[:2000]}, spacecraft_id=job.spacecraft_id)


def _fetch(
    factory: Any, after: int, scope: Collection[int] | None, types: list[str]
) -> list[tuple[int, str, str]]:
    with factory() as s:
        rows = since(s, after, spacecraft_ids=scope, types=types)
        dump = json.dumps
        return [(e.id, e.type, dump(webhooks.payload(e), separators=(",", ":"))) for e in rows]


async def stream(
    factory: Any,
    disconnected: Callable[[], Awaitable[bool]],
    *,
    cursor: int,
    scope: Collection[int] | None,
    types: list[str],
    poll_s: float,
    keepalive_s: float,
) -> AsyncIterator[bytes]:
    """Server-sent events after ``cursor`` (``id``, ``event``, ``data`` = the webhook payload),
    polling the table every ``poll_s``; a comment every ``keepalive_s`` while idle. Shared by
    ``GET /events`` and the dashboard's ``/ui/events``."""
    yield b": connected\n\n"  # a comment: headers and a first byte at once
    quiet_since = time.monotonic()
    while not await disconnected():
        rows = await asyncio.to_thread(_fetch, factory, cursor, scope, types)
        for eid, etype, data in rows:
            cursor = eid
            yield f"id: {eid}\nevent: {etype}\ndata: {data}\n\n".encode()
        if rows:
            quiet_since = time.monotonic()
        elif time.monotonic() - quiet_since > keepalive_s:
            quiet_since = time.monotonic()
            yield b": keep-alive\n\n"
        await asyncio.sleep(poll_s)
