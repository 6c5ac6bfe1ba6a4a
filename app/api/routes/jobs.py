"""Background jobs (docs/http.md: ``GET /jobs/{job_id}``).

The API shows four states: ``queued`` (also a job waiting for a retry: ``error`` holds the
failure of its last attempt and ``next_attempt_at`` when it runs again), ``running``,
``succeeded`` and ``failed`` (a job that failed on an input error, or ``dead: true`` after its
last retry; ``error`` says why).
"""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response

from app.api.deps import PageDep, SessionDep, Viewer
from app.api.problems import problem_responses
from app.api.schemas import JobOut
from app.db.queue import get_job, list_jobs
from app.errors import NotFoundError
from app.ids import Id, id_query
from app.services import scopes

router = APIRouter(prefix="/jobs", tags=["jobs"])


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
    response_model=JobOut,
    response_model_exclude_unset=True,
    responses=problem_responses(401, 404),
)
def get_job_status(job_id: Id, session: SessionDep, principal: Viewer) -> JobOut:
    job = get_job(session, job_id)
    if not scopes.visible(principal, job.spacecraft_id):
        raise NotFoundError(f"job {job_id} not found")
    return JobOut.of(job)


@router.get(
    "",
    summary="List jobs",
    description=(
        "Newest first, optionally of one spacecraft and in one state (`failed` includes dead "
        "jobs); total in `X-Total-Count`. Role: viewer."
    ),
    response_model=list[JobOut],
    response_model_exclude_unset=True,
    responses=problem_responses(401, 422),
)
def list_all_jobs(
    session: SessionDep,
    page: PageDep,
    response: Response,
    principal: Viewer,
    spacecraft_id: Annotated[int | None, id_query("only this spacecraft")] = None,
    status: Annotated[
        Literal["queued", "running", "succeeded", "failed", "dead"] | None,
        Query(description="only this state"),
    ] = None,
) -> list[JobOut]:
    rows, total = list_jobs(
        session,
        spacecraft_id=spacecraft_id,
        status=status,
        limit=page.limit,
        offset=page.offset,
        only=scopes.limit(principal),
    )
    response.headers["X-Total-Count"] = str(total)
    return [JobOut.of(j) for j in rows]
