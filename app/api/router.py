"""Every router of the HTTP API, collected: ``API_ROUTERS`` are served under ``API_PREFIX``, and
``root_router`` serves the operations endpoints (/healthz, /readyz, /metrics) at / as well."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import APIRouter, FastAPI

from app import metrics
from app.api.routes import (
    approvals,
    audit,
    bias,
    corrected,
    ephemerides,
    estimations,
    events,
    hapi,
    health,
    indices,
    jobs,
    keys,
    passes,
    series,
    spacecraft,
    webhooks,
)

API_PREFIX = "/api/v1"


@asynccontextmanager
async def _database_metrics(app: FastAPI) -> AsyncIterator[None]:
    """While the app runs, /metrics reads the job and alert figures from its database."""
    with metrics.DATABASE.watch(app.state.sessionmaker):
        yield


#: the routers in the order of the documentation (their tags are listed in this order)
_DOCUMENTED = (
    health,
    spacecraft,
    ephemerides,
    passes,
    keys,
    estimations,
    jobs,
    bias,
    corrected,
    series,
    approvals,
    audit,
    webhooks,
    events,
    indices,
)
#: the routers a request is matched against first: routes are tried in order, so the
#: endpoints dashboards poll (current bias, history) are found after the fewest tries
_FIRST = (bias,)

OPENAPI_TAGS = [
    {"name": name}
    for name in dict.fromkeys(str(t) for m in (*_DOCUMENTED, hapi) for t in m.router.tags)
]

#: the routers served under ``API_PREFIX``, each included by the app itself: one level of
#: inclusion, so a request is matched against their routes without another router between
API_ROUTERS = tuple(m.router for m in (*_FIRST, *(m for m in _DOCUMENTED if m not in _FIRST)))
#: no routes: while the app runs, /metrics reads the job and alert figures from its database
metrics_router = APIRouter(lifespan=_database_metrics)

root_router = APIRouter()
root_router.include_router(health.router, include_in_schema=False)
root_router.include_router(hapi.router)
