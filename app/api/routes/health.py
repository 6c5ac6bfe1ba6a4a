"""Operations endpoints: liveness, readiness, Prometheus metrics (at / and under /api/v1)."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from sqlalchemy import text
from sqlalchemy.exc import SQLAlchemyError

from app import metrics
from app.api.deps import OpenSessionDep, Viewer
from app.api.problems import outage_error, problem_responses
from app.db.migrate import current_revision
from app.errors import UnavailableError
from app.services import scopes

router = APIRouter(tags=["operations"])


@router.get(
    "/healthz",
    summary="Liveness",
    description="The process is up and answering. No key needed.",
    responses={200: {"content": {"application/json": {"example": {"status": "ok"}}}}},
)
def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get(
    "/readyz",
    summary="Readiness",
    description=(
        "The database answers `SELECT 1` and its schema is at the latest migration; else 503 "
        "problem+json. No key needed."
    ),
    responses={
        200: {
            "content": {"application/json": {"example": {"status": "ready", "database": "sqlite"}}}
        },
        **problem_responses(503),
    },
)
def readyz(request: Request, session: OpenSessionDep) -> dict[str, str]:
    try:
        session.execute(text("SELECT 1"))
        engine = session.get_bind()
        session.rollback()
        rev = current_revision(engine)  # type: ignore[arg-type]
    except SQLAlchemyError as exc:
        raise outage_error(exc) from None
    head = request.app.state.head_revision
    if rev != head:
        raise UnavailableError(
            f"database schema is at revision {rev}, not {head}: run 'magbias migrate'"
        )
    return {"status": "ready", "database": session.get_bind().dialect.name}


@router.get(
    "/metrics",
    summary="Prometheus metrics",
    description=(
        "Prometheus text format: request counts and latencies by method, route template and "
        "status; passes and samples ingested. Needs a key (role viewer): give the scraper a "
        "viewer key as a bearer token."
    ),
    response_class=Response,
    responses={
        200: {
            "content": {
                "text/plain": {
                    "example": "magbias_samples_ingested_total 864000.0\n"
                    'magbias_http_requests_total{method="GET",route="/healthz",status="200"} 3.0\n'
                }
            }
        },
        **problem_responses(401),
    },
)
def metrics_endpoint(principal: Viewer) -> Response:
    text = scopes.filter_metrics(metrics.render().decode(), principal)
    return Response(text, media_type=metrics.CONTENT_TYPE)
