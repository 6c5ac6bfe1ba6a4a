"""Shared dependencies as ``Annotated`` aliases: settings, the per-request session, the caller
and role checks (admin ⊃ operator ⊃ viewer)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Annotated, Any

from fastapi import Depends, Path, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session, sessionmaker

from app.db.session import write_session
from app.services.auth import Principal, authenticate, require
from app.settings import Settings

_bearer = HTTPBearer(
    auto_error=False,
    scheme_name="ApiKey",
    description="An API key: `Authorization: Bearer mbk_...` (see `magbias apikey create`).",
)


def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def get_sessionmaker(request: Request) -> sessionmaker[Session]:
    factory: sessionmaker[Session] = request.app.state.sessionmaker
    return factory


_READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def get_session(request: Request) -> Iterator[Session]:
    """The request's session: a writer (SQLite ``BEGIN IMMEDIATE``) for every method that may
    change something, so a read-then-write never meets a stale snapshot (``app.db.session``)."""
    factory = get_sessionmaker(request)
    if request.method in _READ_METHODS:
        with factory() as session:
            yield session
    else:
        with write_session(factory) as session:
            yield session


SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionFactoryDep = Annotated[sessionmaker[Session], Depends(get_sessionmaker)]
SessionDep = Annotated[Session, Depends(get_session)]


def current_principal(
    request: Request,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Principal:
    """The caller, from a short session of its own (so no transaction stays open while a
    large upload body is read)."""
    with get_sessionmaker(request)() as session:
        principal = authenticate(session, creds.credentials if creds else None)
    request.state.principal = principal
    return principal


CurrentPrincipal = Annotated[Principal, Depends(current_principal)]


def require_role(role: str) -> Callable[[Principal], Principal]:
    def check(principal: CurrentPrincipal) -> Principal:
        return require(principal, role)

    check.__name__ = f"require_{role}"
    return check


Viewer = Annotated[Principal, Depends(require_role("viewer"))]
Operator = Annotated[Principal, Depends(require_role("operator"))]
Admin = Annotated[Principal, Depends(require_role("admin"))]

MAX_PAGE = 1000
#: the largest id (ids are 64-bit): a larger one answers 422, a smaller unknown one 404
MAX_ID = 2**63 - 1

#: a path id: a positive 64-bit integer
Id = Annotated[int, Path(ge=1, le=MAX_ID, description="a positive 64-bit id")]


def id_query(description: str) -> Any:
    """A query parameter holding an id (positive 64-bit integer)."""
    return Query(ge=1, le=MAX_ID, description=description)


class Page:
    """``limit`` (default 100, max 1000) and ``offset`` query parameters."""

    def __init__(
        self,
        limit: Annotated[int, Query(ge=1, le=MAX_PAGE, description="page size")] = 100,
        offset: Annotated[int, Query(ge=0, le=MAX_ID, description="rows to skip")] = 0,
    ) -> None:
        self.limit = limit
        self.offset = offset


PageDep = Annotated[Page, Depends()]
