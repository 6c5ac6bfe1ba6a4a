"""The FastAPI application factory."""

from __future__ import annotations

import importlib
import importlib.util
import logging
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI

from app import __version__
from app.api import problems
from app.api.deps import install_auth_first
from app.api.middleware import RequestContextMiddleware
from app.api.routes import bias, corrected, estimations, health, jobs, keys, passes, spacecraft
from app.db.migrate import head_revision
from app.db.session import make_engine, make_sessionmaker
from app.settings import Settings, get_settings
from app.ui import install as install_ui

API_PREFIX = "/api/v1"
_log = logging.getLogger("magbias")

_DESCRIPTION = """
Satellite magnetometer bias estimation (KR 10-0666160, orbit geometry, and companions).

Every call except `/healthz`, `/readyz`, `/docs` and `/openapi.json` needs an API key:
`Authorization: Bearer <key>`. Roles: viewer (read), operator (upload passes and TLEs, trigger
estimations), admin (spacecraft and keys). Errors are `application/problem+json` (RFC 9457).
Units: nT, km, km/s, seconds; times are UTC (ISO 8601 or Unix seconds).
"""


def _start_background(settings: Settings, worker: bool, scheduler: bool) -> Callable[[], object]:
    """Start the job worker/scheduler (``app.jobs.runtime.start_background``) if that module
    exists; otherwise log one warning. An error inside the module is not hidden."""
    try:
        found = importlib.util.find_spec("app.jobs.runtime") is not None
    except ModuleNotFoundError:
        found = False
    if not found:
        _log.warning("background jobs are not available (no app.jobs.runtime); API only")
        return lambda: None
    runtime = importlib.import_module("app.jobs.runtime")
    stop: Callable[[], object] = runtime.start_background(
        settings, worker=worker, scheduler=scheduler
    )
    return stop


def create_app(
    settings: Settings | None = None, *, worker: bool = False, scheduler: bool = False
) -> FastAPI:
    """The API. ``worker``/``scheduler``: run those roles inside the app's lifespan."""
    settings = settings or get_settings()
    engine = make_engine(settings.database_url)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        stop = _start_background(settings, worker, scheduler) if (worker or scheduler) else None
        try:
            yield
        finally:
            if stop is not None:
                stop()
            engine.dispose()

    app = FastAPI(
        title="magbias",
        version=__version__,
        description=_DESCRIPTION,
        lifespan=lifespan,
        docs_url="/docs",
        openapi_url="/openapi.json",
    )
    app.state.settings = settings
    app.state.engine = engine
    app.state.sessionmaker = make_sessionmaker(engine)
    app.state.head_revision = head_revision()
    problems.install(app)
    app.add_middleware(RequestContextMiddleware)
    for prefix in ("", API_PREFIX):
        app.include_router(health.router, prefix=prefix, include_in_schema=prefix == API_PREFIX)
    app.include_router(spacecraft.router, prefix=API_PREFIX)
    app.include_router(passes.router, prefix=API_PREFIX)
    app.include_router(keys.router, prefix=API_PREFIX)
    for r in (estimations.router, jobs.router, bias.router, corrected.router):
        app.include_router(r, prefix=API_PREFIX)
    install_ui(app)
    install_auth_first(app)
    _problem_validation_schema(app)
    return app


def _problem_validation_schema(app: FastAPI) -> None:
    """Document request-validation errors as they are answered: 422 problem+json.

    FastAPI lists its default ``HTTPValidationError`` (application/json) for every operation
    with parameters; the service answers those errors as problem+json (app.api.problems)."""
    default = app.openapi
    problem_422 = problems.problem_responses(422)[422]
    problem_422 = {
        **problem_422,
        "content": {
            problems.PROBLEM_MEDIA_TYPE: {
                "example": {
                    "type": "urn:magbias:problem:invalid-request",
                    "title": "Invalid request",
                    "status": 422,
                    "detail": "path.spacecraft_id: Input should be a valid integer",
                    "errors": [
                        {
                            "field": "path.spacecraft_id",
                            "message": "Input should be a valid integer",
                        }
                    ],
                }
            }
        },
    }

    def openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        schema = default()
        for path in schema.get("paths", {}).values():
            for op in path.values():
                resp = op.get("responses", {}) if isinstance(op, dict) else {}
                r422 = resp.get("422")
                if r422 and "application/json" in r422.get("content", {}):
                    ref = str(r422["content"]["application/json"].get("schema", {}))
                    if "HTTPValidationError" in ref:
                        resp["422"] = problem_422
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]
