"""The job queue, in the service database (SQLite or PostgreSQL): storage below the services,
used by the services to enqueue and by ``app.jobs`` to claim and finish jobs.

States: ``queued`` -> ``running`` -> ``succeeded`` | ``failed`` (input error, never retried) |
``dead`` (retryable errors until ``max_attempts``); a failed attempt that may be retried goes
back to ``queued`` with ``scheduled_at`` in the future (backoff) and its error kept.

Claiming is one statement. PostgreSQL: a CTE selects the next due job ``FOR UPDATE SKIP
LOCKED`` and feeds ``UPDATE ... RETURNING``, so any number of workers on any number of machines
never claim the same job and never wait for each other. SQLite: ``UPDATE ... WHERE id =
(SELECT ...) RETURNING`` in a writer transaction (``BEGIN IMMEDIATE``), which serialises the
claimers of the one database file.

A claimed job is leased to its worker until ``lease_expires_at``; the worker's heartbeats
extend the lease. A running job whose lease expired (its worker died) is claimable again, as
its next attempt. Every later write of the worker is fenced by (id, worker_id, attempts,
status running): a worker that lost its lease can neither complete nor fail the job.

Times are aware UTC datetimes from the caller's clock (``now``, default the current time);
several machines need synchronised clocks (NTP), the lease being tens of seconds.
"""

from __future__ import annotations

import datetime as dt
import threading
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Any, TypeVar

from sqlalchemy import String, and_, case, cast, func, literal, literal_column, or_, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.sql.elements import ColumnClause

from app.db.jobs_models import Job
from app.db.session import is_postgres, write_session
from app.db.types import utcnow
from app.errors import InvalidInputError, NotFoundError

from .retry import Decision, RetryStrategy

T = TypeVar("T")
_QUEUED: ColumnClause[str] = literal_column("'queued'")
_RUNNING: ColumnClause[str] = literal_column("'running'")
#: longest error text kept (the rest is cut, with a note)
MAX_ERROR_CHARS = 8000
#: set whenever this process enqueues a job: wakes an idle in-process worker at once
ENQUEUED = threading.Event()


@dataclass(frozen=True)
class ClaimedJob:
    """A job leased to this worker (a snapshot of the row as claimed)."""

    id: int
    kind: str
    spacecraft_id: int | None
    params: dict[str, Any]
    attempt: int
    max_attempts: int
    worker_id: str
    lease_expires_at: dt.datetime
    #: the previous error (a lease expiry of a dead worker, or the failure being retried)
    previous_error: str | None
    created_at: dt.datetime | None = None
    #: when this attempt was claimed
    started_at: dt.datetime | None = None


#: called in the claiming or completing transaction, before its commit (the job's events)
ClaimHook = Callable[[Session, ClaimedJob], None]
DoneHook = Callable[[Session, ClaimedJob, dict[str, Any], dt.datetime], None]
#: (session, job, decision ``failed`` | ``dead``, error, now)
FailHook = Callable[[Session, ClaimedJob, str, str, dt.datetime], None]


def _now(now: dt.datetime | None) -> dt.datetime:
    return now if now is not None else utcnow()


def clip_error(text: str) -> str:
    if len(text) <= MAX_ERROR_CHARS:
        return text
    return text[: MAX_ERROR_CHARS - 40] + f"... [{len(text) - MAX_ERROR_CHARS + 40} chars cut]"


def enqueue(
    session: Session,
    *,
    kind: str,
    params: dict[str, Any],
    max_attempts: int,
    spacecraft_id: int | None = None,
    scheduled_at: dt.datetime | None = None,
    now: dt.datetime | None = None,
) -> Job:
    """Add a job (committed) and return it."""
    t = _now(now)
    job = Job(
        kind=kind,
        spacecraft_id=spacecraft_id,
        status="queued",
        params=params,
        attempts=0,
        max_attempts=max_attempts,
        scheduled_at=scheduled_at or t,
        created_at=t,
    )
    session.add(job)
    session.commit()
    ENQUEUED.set()
    return job


def enqueue_slot(
    session: Session,
    *,
    spacecraft_id: int,
    slot: dt.datetime,
    kind: str,
    params: dict[str, Any],
    max_attempts: int,
    now: dt.datetime | None = None,
) -> int | None:
    """Enqueue the job of a schedule slot unless that (spacecraft, slot) already has one:
    ``INSERT ... ON CONFLICT (spacecraft_id, schedule_slot) DO NOTHING``. Returns the new job
    id, or None when the slot was already enqueued (by this or any other scheduler)."""
    t = _now(now)
    values = {
        "kind": kind,
        "spacecraft_id": spacecraft_id,
        "status": "queued",
        "params": params,
        "attempts": 0,
        "max_attempts": max_attempts,
        "scheduled_at": t,
        "created_at": t,
        "schedule_slot": slot,
    }
    ins = (postgresql.insert if is_postgres(session) else sqlite.insert)(Job)
    stmt = (
        ins.values(**values)
        .on_conflict_do_nothing(index_elements=["spacecraft_id", "schedule_slot"])
        .returning(Job.id)
    )
    new_id = session.execute(stmt).scalar_one_or_none()
    session.commit()
    if new_id is None:
        return None
    ENQUEUED.set()
    return int(new_id)


def _due(now: dt.datetime) -> Any:
    return or_(
        and_(Job.status == _QUEUED, Job.scheduled_at <= now),
        and_(Job.status == _RUNNING, Job.lease_expires_at < now),
    )


def claim(
    factory: sessionmaker[Session],
    worker_id: str,
    *,
    lease_s: float,
    kinds: tuple[str, ...] | None = None,
    now: dt.datetime | None = None,
    on_claim: ClaimHook | None = None,
) -> ClaimedJob | None:
    """Lease the next due job to ``worker_id`` (one statement; see the module docstring).

    Due: queued with ``scheduled_at <= now``, or running with an expired lease. Oldest
    ``scheduled_at`` first. The attempt counter is incremented. None when nothing is due.
    ``on_claim(session, job)`` runs in the claiming transaction (what it adds is committed
    with the claim, or rolled back with it).
    """
    t = _now(now)
    lease = t + dt.timedelta(seconds=lease_s)
    cond = _due(t)
    if kinds is not None:
        cond = and_(cond, Job.kind.in_(kinds))
    pick = select(Job.id).where(cond).order_by(Job.scheduled_at, Job.id).limit(1)
    lost_note = (
        literal("lease expired: worker ")
        + func.coalesce(Job.worker_id, "?")
        + literal(" stopped heartbeating during attempt ")
        + cast(Job.attempts, String)
    )
    values = {
        "status": "running",
        "attempts": Job.attempts + 1,
        "worker_id": worker_id,
        "started_at": t,
        "heartbeat_at": t,
        "lease_expires_at": lease,
        "progress": None,
        "error": case((Job.status == _RUNNING, lost_note), else_=Job.error),
    }
    with write_session(factory) as s:
        if is_postgres(s):
            nxt = pick.with_for_update(skip_locked=True).cte("next_job")
            stmt = update(Job).where(Job.id == nxt.c.id)
        else:
            stmt = update(Job).where(Job.id == pick.scalar_subquery())
        row = s.execute(
            stmt.values(**values).returning(
                Job.id,
                Job.kind,
                Job.spacecraft_id,
                Job.params,
                Job.attempts,
                Job.max_attempts,
                Job.error,
                Job.created_at,
            )
        ).one_or_none()
        if row is None:
            s.commit()
            return None
        job = ClaimedJob(
            id=int(row.id),
            kind=str(row.kind),
            spacecraft_id=None if row.spacecraft_id is None else int(row.spacecraft_id),
            params=dict(row.params or {}),
            attempt=int(row.attempts),
            max_attempts=int(row.max_attempts),
            worker_id=worker_id,
            lease_expires_at=lease,
            previous_error=row.error,
            created_at=row.created_at,
            started_at=t,
        )
        if on_claim is not None:
            on_claim(s, job)
        s.commit()
    return job


def _owned(job: ClaimedJob) -> Any:
    return and_(
        Job.id == job.id,
        Job.worker_id == job.worker_id,
        Job.attempts == job.attempt,
        Job.status == _RUNNING,
    )


def heartbeat(
    factory: sessionmaker[Session],
    job: ClaimedJob,
    *,
    lease_s: float,
    progress: str | None = None,
    now: dt.datetime | None = None,
) -> bool:
    """Extend the lease (and record ``progress`` if given). False: the lease is lost (the job
    was taken over after an expiry, or released) and the worker must drop it."""
    t = _now(now)
    values: dict[str, Any] = {
        "heartbeat_at": t,
        "lease_expires_at": t + dt.timedelta(seconds=lease_s),
    }
    if progress is not None:
        values["progress"] = progress[:500]
    with write_session(factory) as s:
        stmt = update(Job).where(_owned(job)).values(**values).returning(Job.id)
        n = s.execute(stmt).first() is not None
        s.commit()
    return bool(n)


def complete(
    factory: sessionmaker[Session],
    job: ClaimedJob,
    store: Callable[[Session], dict[str, Any]],
    *,
    now: dt.datetime | None = None,
    on_done: DoneHook | None = None,
) -> bool:
    """Finish a job successfully, atomically with its side effects.

    In one writer transaction: lock the job row if this worker still owns it, call
    ``store(session)`` (it adds the job's results, e.g. estimates, and returns the job's
    ``result``), mark the job succeeded and call ``on_done(session, job, result, now)``.
    False (and nothing stored) when the lease was lost.
    """
    t = _now(now)
    with write_session(factory) as s:
        q = select(Job.id).where(_owned(job))
        if is_postgres(s):
            q = q.with_for_update()
        if s.execute(q).scalar_one_or_none() is None:
            s.rollback()
            return False
        result = store(s)
        s.execute(
            update(Job)
            .where(Job.id == job.id)
            .values(
                status="succeeded",
                result=result,
                finished_at=t,
                lease_expires_at=None,
                progress="done",
            )
        )
        if on_done is not None:
            on_done(s, job, result, t)
        s.commit()
    return True


def fail(
    factory: sessionmaker[Session],
    job: ClaimedJob,
    error: str,
    *,
    retryable: bool,
    strategy: RetryStrategy,
    now: dt.datetime | None = None,
    on_final: FailHook | None = None,
) -> Decision | None:
    """Record a failed attempt: back to ``queued`` after the backoff delay, or ``failed``
    (not retryable) or ``dead`` (no attempt left). None when the lease was lost.
    ``on_final(session, job, decision, error, now)`` runs in the same transaction when the
    job ends failed or dead."""
    t = _now(now)
    decision = strategy.decide(job.attempt, retryable=retryable, max_attempts=job.max_attempts)
    text = clip_error(error)
    values: dict[str, Any] = {"error": text, "lease_expires_at": None}
    if decision == "retry":
        values.update(
            status="queued",
            scheduled_at=t + dt.timedelta(seconds=strategy.delay_s(job.attempt)),
            worker_id=None,
            progress=None,
        )
    else:
        values.update(status=decision, finished_at=t)
    with write_session(factory) as s:
        stmt = update(Job).where(_owned(job)).values(**values).returning(Job.id)
        n = s.execute(stmt).first() is not None
        if n and decision != "retry" and on_final is not None:
            on_final(s, job, decision, text, t)
        s.commit()
    return decision if n else None


def release(
    factory: sessionmaker[Session], job: ClaimedJob, *, now: dt.datetime | None = None
) -> bool:
    """Give a job back unfinished (graceful shutdown): queued again, due now, and the attempt
    is not counted. False when the lease was already lost."""
    t = _now(now)
    with write_session(factory) as s:
        n = (
            s.execute(
                update(Job)
                .where(_owned(job))
                .values(
                    status="queued",
                    attempts=Job.attempts - 1,
                    worker_id=None,
                    lease_expires_at=None,
                    scheduled_at=t,
                    progress=None,
                )
                .returning(Job.id)
            ).first()
            is not None
        )
        s.commit()
    return bool(n)


# --------------------------------------------------------------------------------------------
# reading


def get_job(session: Session, job_id: int) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise NotFoundError(f"job {job_id} not found")
    return job


#: the API's four states (docs/http.md) for each internal state
API_STATUS = {
    "queued": "queued",
    "running": "running",
    "succeeded": "succeeded",
    "failed": "failed",
    "dead": "failed",
}


def list_jobs(
    session: Session,
    *,
    spacecraft_id: int | None = None,
    status: str | None = None,
    limit: int = 100,
    offset: int = 0,
    only: Collection[int] | None = None,
) -> tuple[list[Job], int]:
    """Jobs, newest first, filtered by spacecraft and by API status (``failed`` includes dead
    jobs), and the total count. ``only``: jobs of these spacecraft only."""
    q = select(Job)
    if only is not None:
        q = q.where(Job.spacecraft_id.in_(list(only)))
    if spacecraft_id is not None:
        q = q.where(Job.spacecraft_id == spacecraft_id)
    if status is not None:
        internal = [k for k, v in API_STATUS.items() if v == status or k == status]
        if not internal:
            raise InvalidInputError(
                f"unknown status {status!r}; use one of queued, running, succeeded, failed, dead",
                errors=[{"field": "query.status", "message": "unknown status"}],
            )
        q = q.where(Job.status.in_(internal))
    total = session.execute(select(func.count()).select_from(q.subquery())).scalar_one()
    rows = session.execute(q.order_by(Job.id.desc()).limit(limit).offset(offset)).scalars()
    return list(rows), int(total)


def counts_by_status(session: Session) -> dict[str, int]:
    rows = session.execute(select(Job.status, func.count()).group_by(Job.status)).all()
    out = dict.fromkeys(("queued", "running", "succeeded", "failed", "dead"), 0)
    out.update({str(k): int(v) for k, v in rows})
    return out
