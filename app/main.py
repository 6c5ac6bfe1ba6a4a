"""The FastAPI application factory."""

from __future__ import annotations

import importlib
import importlib.util
import logging
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

from fastapi import FastAPI

from app import __version__
from app.api import problems
from app.api.audit_hook import AuditMiddleware
from app.api.caching import RENDERED_CACHE_BYTES, RenderedCache
from app.api.deps import install_auth_first
from app.api.middleware import RequestContextMiddleware
from app.api.router import API_PREFIX, API_ROUTERS, OPENAPI_TAGS, metrics_router, root_router
from app.db.migrate import head_revision
from app.db.session import engine_for, make_read_sessionmaker, make_sessionmaker
from app.services.upload_memory import UploadMemoryBudget, default_budget_bytes
from app.settings import Settings, get_settings
from app.ui import install as install_ui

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
    engine = engine_for(settings)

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
        openapi_tags=OPENAPI_TAGS,
        openapi_url="/openapi.json",
    )
    app.state.settings = settings
    app.state.engine = engine
    app.state.sessionmaker = make_sessionmaker(engine)
    app.state.read_sessionmaker = make_read_sessionmaker(engine)
    app.state.head_revision = head_revision()
    app.state.upload_memory = UploadMemoryBudget(
        settings.upload_memory_bytes or default_budget_bytes()
    )
    app.state.rendered_cache = RenderedCache(RENDERED_CACHE_BYTES)
    problems.install(app)
    app.add_middleware(AuditMiddleware)  # inside the request context: reads its request id
    app.add_middleware(RequestContextMiddleware)
    app.include_router(root_router)
    app.include_router(metrics_router)
    for api_router in API_ROUTERS:
        app.include_router(api_router, prefix=API_PREFIX)
    install_ui(app)
    install_auth_first(app)
    return app
