"""Shared dependencies as ``Annotated`` aliases: settings, the per-request session, the caller
and role checks (admin ⊃ operator ⊃ viewer)."""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from typing import Annotated

from fastapi import Depends, FastAPI, Query, Request
from fastapi.dependencies.models import Dependant
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.responses import Response

from app.api.problems import (
    http_error_response,
    service_error_response,
    validation_error_response,
)
from app.api.ratelimit import RateLimits
from app.db.session import open_write_session
from app.errors import ServiceError
from app.ids import MAX_ID
from app.services import scopes
from app.services.auth import ROLES, KeyCache, Principal, authenticate_request, require
from app.settings import Settings

_bearer = HTTPBearer(
    auto_error=False,
    scheme_name="ApiKey",
    description="An API key: `Authorization: Bearer mbk_...` (see `magbias apikey create`).",
)


# Dependencies that do no I/O are ``async def``: FastAPI runs a plain ``def`` dependency in
# the thread pool, a thread hop per request for reading an attribute.


def get_sessionmaker(request: Request) -> sessionmaker[Session]:
    factory: sessionmaker[Session] = request.app.state.sessionmaker
    return factory


def get_read_sessionmaker(request: Request) -> sessionmaker[Session]:
    """Sessions for reads only (app.db.session.make_read_sessionmaker)."""
    factory: sessionmaker[Session] = request.app.state.read_sessionmaker
    return factory


async def _settings_dep(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


async def _sessionmaker_dep(request: Request) -> sessionmaker[Session]:
    return get_sessionmaker(request)


async def _read_sessionmaker_dep(request: Request) -> sessionmaker[Session]:
    return get_read_sessionmaker(request)


_READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


@asynccontextmanager
async def _request_session(request: Request) -> AsyncIterator[Session]:
    """The request's session: a writer (SQLite ``BEGIN IMMEDIATE``) for every method that may
    change something, so a read-then-write never meets a stale snapshot (``app.db.session``).

    Opened on the event loop where that does no I/O (a reader connects at its first query)
    and closed there when no connection is held; the rest runs in the thread pool."""
    factory = get_sessionmaker(request)
    if request.method in _READ_METHODS:
        session = factory()
    else:
        session = await run_in_threadpool(open_write_session, factory)
    try:
        yield session
    finally:
        if session.in_transaction():
            await run_in_threadpool(session.close)
        else:
            session.close()


async def get_open_session(request: Request) -> AsyncIterator[Session]:
    """The request's session (:func:`_request_session`), closed when the request ends, also
    when the endpoint raised."""
    async with _request_session(request) as session:
        yield session


SettingsDep = Annotated[Settings, Depends(_settings_dep)]
SessionFactoryDep = Annotated[sessionmaker[Session], Depends(_sessionmaker_dep)]
#: sessions for an endpoint that only reads (autocommit on PostgreSQL: one round trip a query)
ReadSessionFactoryDep = Annotated[sessionmaker[Session], Depends(_read_sessionmaker_dep)]
#: a session without a caller (readiness)
OpenSessionDep = Annotated[Session, Depends(get_open_session)]


async def current_principal(
    request: Request,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Principal:
    """The caller, from the key cache (app.services.auth.KeyCache) or else a short session of
    its own in the thread pool (so no transaction stays open while a large upload body is
    read); records the key's last use."""
    found = getattr(request.state, "principal", None)
    if isinstance(found, Principal):
        return found
    principal = await _authenticate(request, creds.credentials if creds else None)
    request.state.principal = principal
    scopes.check_path(principal, request.path_params)
    return principal


async def _authenticate(request: Request, key: str | None) -> Principal:
    cache: KeyCache = request.app.state.key_cache
    found = cache.get(key)
    if found is not None:
        return found
    return await run_in_threadpool(
        authenticate_request, get_sessionmaker(request), key, cache, get_read_sessionmaker(request)
    )


CurrentPrincipal = Annotated[Principal, Depends(current_principal)]


def require_role(role: str) -> Callable[[Principal], Awaitable[Principal]]:
    async def check(principal: CurrentPrincipal) -> Principal:
        return require(principal, role)

    check.__name__ = f"require_{role}"
    check.magbias_role = role  # type: ignore[attr-defined]
    return check


def rate_limited(kind: str) -> Callable[[Request, Principal], Awaitable[None]]:
    """A dependency counting the call against the caller's ``kind`` rate limit
    (app.api.ratelimit); 429 when over. Resolved before an upload body is read."""

    async def check(request: Request, principal: CurrentPrincipal) -> None:
        limits: RateLimits = request.app.state.rate_limits
        limits.hit(kind, principal)

    check.__name__ = f"rate_limited_{kind}"
    return check


def _roles(dependant: Dependant) -> list[str]:
    role = getattr(dependant.call, "magbias_role", None)
    found = [str(role)] if role is not None else []
    for sub in dependant.dependencies:
        found += _roles(sub)
    return found


def install_auth_first(app: FastAPI) -> None:
    """Authentication and role come before the body: FastAPI parses a JSON body before it
    resolves dependencies, so a malformed body would answer 422 to anyone. The handler of
    request-validation errors first checks the caller of a route that needs a role and
    answers 401/403 when that fails; else the 422 as usual. Also sets up the rate limits."""
    app.state.rate_limits = RateLimits(app.state.settings)
    app.state.key_cache = KeyCache(app.state.settings.auth_cache_s)

    async def caller_problem(request: Request) -> Response | None:
        route = request.scope.get("route")
        roles = _roles(route.dependant) if isinstance(route, APIRoute) else []
        if roles and not isinstance(getattr(request.state, "principal", None), Principal):
            try:
                principal = await _authenticate(request, _bearer_key(request))
                require(principal, max(roles, key=ROLES.index))
                scopes.check_path(principal, request.path_params)
            except ServiceError as err:
                return service_error_response(err)
        return None

    async def validation_error(request: Request, exc: Exception) -> Response:
        return await caller_problem(request) or await validation_error_response(request, exc)

    async def http_error(request: Request, exc: Exception) -> Response:
        # FastAPI answers a body it cannot decode (not UTF-8) with a bare 400, before the
        # dependencies: the caller first, then 422 naming the body like any invalid body
        assert isinstance(exc, StarletteHTTPException)
        if exc.status_code == 400 and exc.detail == _UNPARSABLE_BODY:
            invalid = RequestValidationError(
                [{"loc": ("body",), "msg": "not valid JSON text (UTF-8)", "type": "json_invalid"}]
            )
            return await validation_error(request, invalid)
        return await http_error_response(request, exc)

    app.add_exception_handler(StarletteHTTPException, http_error)
    app.add_exception_handler(RequestValidationError, validation_error)


#: FastAPI's detail for a request body it could not decode
_UNPARSABLE_BODY = "There was an error parsing the body"


def _bearer_key(request: Request) -> str | None:
    scheme, _, credentials = request.headers.get("authorization", "").partition(" ")
    return (credentials.strip() or None) if scheme.lower() == "bearer" else None


async def get_session(request: Request, _: CurrentPrincipal) -> AsyncIterator[Session]:
    """:func:`get_open_session` for an authenticated caller: the caller is checked (and its
    last use recorded) before the request's transaction starts."""
    async with _request_session(request) as session:
        yield session


SessionDep = Annotated[Session, Depends(get_session)]


class CallerInThread:
    """The caller of a read endpoint, authenticated in the endpoint's own thread
    (:meth:`check`) together with its query: the polled endpoints (current bias, history)
    then take one thread hop per request instead of two (one for the key, one for the
    estimates). The same checks as :data:`Viewer` + :data:`SessionDep`, in the same order:
    the key (401), the role (403), the path's spacecraft scope (404), then the query."""

    def __init__(self, request: Request, key: str | None, role: str) -> None:
        self.request, self.key, self.role = request, key, role

    def check(self) -> Principal:
        """The caller (ServiceError when not allowed); blocking: call it in the thread."""
        request = self.request
        found = getattr(request.state, "principal", None)
        if not isinstance(found, Principal):
            cache: KeyCache = request.app.state.key_cache
            found = authenticate_request(
                get_sessionmaker(request), self.key, cache, get_read_sessionmaker(request)
            )
            request.state.principal = found
        require(found, self.role)
        scopes.check_path(found, request.path_params)
        return found


async def _viewer_in_thread(
    request: Request,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> CallerInThread:
    return CallerInThread(request, creds.credentials if creds else None, "viewer")


_viewer_in_thread.magbias_role = "viewer"  # type: ignore[attr-defined]
#: a viewer checked by the endpoint itself (``caller.check()`` first thing in its thread)
ViewerInThread = Annotated[CallerInThread, Depends(_viewer_in_thread)]

Viewer = Annotated[Principal, Depends(require_role("viewer"))]
Operator = Annotated[Principal, Depends(require_role("operator"))]
Admin = Annotated[Principal, Depends(require_role("admin"))]

MAX_PAGE = 1000


#: the largest id (ids are 64-bit): a larger one answers 422, a smaller unknown one 404
class Page:
    """``limit`` (default 100, max 1000) and ``offset`` query parameters."""

    def __init__(self, limit: int = 100, offset: int = 0) -> None:
        self.limit = limit
        self.offset = offset


async def _page(
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE, description="page size")] = 100,
    offset: Annotated[int, Query(ge=0, le=MAX_ID, description="rows to skip")] = 0,
) -> Page:
    return Page(limit, offset)


PageDep = Annotated[Page, Depends(_page)]
