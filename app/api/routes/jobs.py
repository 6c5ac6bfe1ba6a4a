"""Background jobs (interfaces.md: ``GET /jobs/{job_id}``).

The API shows four states: ``queued`` (also a job waiting for a retry: ``error`` holds the
failure of its last attempt and ``next_attempt_at`` when it runs again), ``running``,
``succeeded`` and ``failed`` (a job that failed on an input error, or ``dead: true`` after its
last retry; ``error`` says why).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Response

from app.api.deps import Id, PageDep, SessionDep, Viewer, id_query
from app.api.problems import problem_responses
from app.db.jobs_models import Job
from app.db.models import utcnow
from app.jobs.queue import API_STATUS, get_job, list_jobs

router = APIRouter(prefix="/jobs", tags=["jobs"])

_JOB_EXAMPLE: dict[str, Any] = {
    "job_id": 7,
    "kind": "estimation",
    "spacecraft_id": 1,
    "status": "succeeded",
    "state": "succeeded",
    "dead": False,
    "attempts": 1,
    "max_attempts": 3,
    "created_at": "2026-03-21T02:00:00.012Z",
    "started_at": "2026-03-21T02:00:00.530Z",
    "finished_at": "2026-03-21T02:00:04.102Z",
    "duration_s": 3.572,
    "progress": "done",
    "trigger": "api",
    "params": {"method": "orbit_geometry", "from": "2026-03-18T02:00:00.000Z"},
    "result": {"method": "orbit_geometry", "bias_nT": [999.9, -803.3, 600.3], "estimate_id": 12},
}
_FAILED_EXAMPLE: dict[str, Any] = {
    "job_id": 8,
    "status": "failed",
    "state": "dead",
    "dead": True,
    "attempts": 3,
    "max_attempts": 3,
    "error": "ValueError: stored pass 4 is unreadable",
}


def _iso(d: Any) -> str | None:
    if d is None:
        return None
    return str(d.isoformat(timespec="milliseconds").replace("+00:00", "Z"))


def job_view(job: Job) -> dict[str, Any]:
    status = API_STATUS[job.status]
    now = utcnow()
    out: dict[str, Any] = {
        "job_id": job.id,
        "kind": job.kind,
        "spacecraft_id": job.spacecraft_id,
        "status": status,
        "state": job.status,
        "dead": job.status == "dead",
        "attempts": job.attempts,
        "max_attempts": job.max_attempts,
        "created_at": _iso(job.created_at),
        "started_at": _iso(job.started_at),
        "finished_at": _iso(job.finished_at),
        "heartbeat_at": _iso(job.heartbeat_at),
        "worker_id": job.worker_id if job.status == "running" else None,
        "progress": job.progress,
        "trigger": (job.params or {}).get("trigger"),
        "schedule_slot": _iso(job.schedule_slot),
        "params": {k: v for k, v in (job.params or {}).items() if k != "config"},
        "config": (job.params or {}).get("config"),
    }
    if job.started_at is not None:
        end = job.finished_at or (now if job.status == "running" else None)
        out["duration_s"] = (
            None if end is None else round((end - job.started_at).total_seconds(), 3)
        )
    if job.status == "queued" and job.attempts > 0:
        out["next_attempt_at"] = _iso(job.scheduled_at)
    if job.error is not None and job.status != "succeeded":
        out["error"] = job.error
    if job.status == "succeeded":
        out["result"] = job.result
    return out


@router.get(
    "/{job_id}",
    summary="Job status",
    description=(
        "`status` is queued, running, succeeded or failed (a dead job, out of retries, is "
        "failed with `dead: true`); `error` for a failed job or one waiting for a retry, "
        "`result` for a succeeded one (an estimation: the estimate's result fields and "
        "`estimate_id`; method 'all': the side-by-side comparison and `estimate_ids`), plus "
        "timing and attempts. Role: viewer."
    ),
    responses={
        200: {
            "content": {
                "application/json": {
                    "examples": {
                        "succeeded": {"value": _JOB_EXAMPLE},
                        "dead": {"value": _FAILED_EXAMPLE},
                    }
                }
            }
        },
        **problem_responses(401, 404),
    },
)
def get_job_status(job_id: Id, session: SessionDep, _: Viewer) -> dict[str, Any]:
    return job_view(get_job(session, job_id))


@router.get(
    "",
    summary="List jobs",
    description=(
        "Newest first, optionally of one spacecraft and in one state (`failed` includes dead "
        "jobs); total in `X-Total-Count`. Role: viewer."
    ),
    responses={
        200: {"content": {"application/json": {"example": [_JOB_EXAMPLE]}}},
        **problem_responses(401, 422),
    },
)
def list_all_jobs(
    session: SessionDep,
    page: PageDep,
    response: Response,
    _: Viewer,
    spacecraft_id: Annotated[int | None, id_query("only this spacecraft")] = None,
    status: Annotated[
        Literal["queued", "running", "succeeded", "failed", "dead"] | None,
        Query(description="only this state"),
    ] = None,
) -> list[dict[str, Any]]:
    rows, total = list_jobs(
        session, spacecraft_id=spacecraft_id, status=status, limit=page.limit, offset=page.offset
    )
    response.headers["X-Total-Count"] = str(total)
    return [job_view(j) for j in rows]
