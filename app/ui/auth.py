"""Dashboard sign-in: server-side sessions. Signing in with an API key creates a session
(``ui_sessions``): the HttpOnly, SameSite=Strict cookie holds a random 256-bit token, the
database only its sha256. A session ends at its expiry (MAGBIAS_UI_SESSION_TTL_S), after
MAGBIAS_UI_SESSION_IDLE_S without a request, on sign-out, and when its key is revoked; the key
itself never leaves the sign-in form.

CSRF: every state-changing form carries a token derived from the session token,
HMAC-SHA256(token, "magbias-ui-csrf-v1"); a page that cannot read the cookie cannot compute it.
The login form itself is protected by a random token that is also set as a short-lived cookie
(double submit), so no other site can sign a browser in with a key of its choosing.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import hmac
import secrets
from dataclasses import dataclass
from urllib.parse import parse_qs

from fastapi import Request
from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker
from starlette.responses import Response

from app.db.models import ApiKey, UiSession
from app.db.session import write_session
from app.db.types import utcnow
from app.errors import ServiceError
from app.services import scopes
from app.services.auth import Principal, active_key, hash_key, principal_of, record_use
from app.settings import Settings

KEY_COOKIE = "magbias_ui_session"
#: ``last_seen_at`` of a session is written at most this often (seconds)
LAST_SEEN_RESOLUTION_S = 30.0
LOGIN_COOKIE = "magbias_ui_login"
COOKIE_PATH = "/ui"
MAX_FORM_BYTES = 16 * 1024
_CSRF_CONTEXT = b"magbias-ui-csrf-v1"


@dataclass(frozen=True)
class UiUser:
    """The signed-in caller and the CSRF token of their forms."""

    principal: Principal
    csrf: str

    @property
    def can_operate(self) -> bool:
        return self.principal.allows("operator")


class LoginRequiredError(Exception):
    """No valid key in the cookie: GET pages redirect to the login page, other calls get 401."""

    def __init__(self, reason: str = "") -> None:
        super().__init__(reason)
        self.reason = reason


class PageError(Exception):
    """A service error met before the route ran (a spacecraft outside the key's scope):
    answered with the dashboard's error page, as the route answers one that does not exist."""

    def __init__(self, error: ServiceError, user: UiUser) -> None:
        super().__init__(error.detail)
        self.error = error
        self.user = user


class FormTooLargeError(Exception):
    """A form body above MAX_FORM_BYTES."""


def csrf_token(key: str) -> str:
    return hmac.new(key.encode("utf-8"), _CSRF_CONTEXT, hashlib.sha256).hexdigest()


def same_token(a: str | None, b: str | None) -> bool:
    return bool(a) and bool(b) and hmac.compare_digest(str(a), str(b))


def new_login_token() -> str:
    return secrets.token_urlsafe(24)


def start_session(factory: sessionmaker[Session], settings: Settings, key: str) -> str:
    """Sign in with an API key (UnauthorizedError if it is not active): a new session;
    returns its token (for the cookie only)."""
    with factory() as s:
        rec = active_key(s, key)
    record_use(factory, rec)
    token = secrets.token_urlsafe(32)
    now = utcnow()
    with write_session(factory) as s:
        s.add(
            UiSession(
                token_sha256=hash_key(token),
                key_id=rec.id,
                created_at=now,
                last_seen_at=now,
                expires_at=now + dt.timedelta(seconds=settings.ui_session_ttl_s),
            )
        )
        s.commit()
    return token


def end_session(factory: sessionmaker[Session], token: str) -> None:
    """Sign out: the session of ``token`` ends (no-op if unknown)."""
    with write_session(factory) as s:
        s.execute(
            update(UiSession)
            .where(UiSession.token_sha256 == hash_key(token), UiSession.ended_at.is_(None))
            .values(ended_at=utcnow())
        )
        s.commit()


def session_principal(factory: sessionmaker[Session], settings: Settings, token: str) -> Principal:
    """The caller of an open session (LoginRequiredError if unknown, ended, expired, idle or
    its key revoked); records the session's and the key's last use."""
    now = utcnow()
    with factory() as s:
        row = s.execute(
            select(UiSession, ApiKey)
            .join(ApiKey, ApiKey.id == UiSession.key_id)
            .where(UiSession.token_sha256 == hash_key(token))
        ).one_or_none()
        if row is None:
            raise LoginRequiredError("unknown session; sign in again")
        sess, rec = row
        principal = principal_of(s, rec)
    idle_s = (now - sess.last_seen_at).total_seconds()
    if sess.ended_at is not None or rec.revoked_at is not None:
        raise LoginRequiredError("the session has ended; sign in again")
    if now >= sess.expires_at or idle_s >= settings.ui_session_idle_s:
        raise LoginRequiredError("the session has expired; sign in again")
    if idle_s >= LAST_SEEN_RESOLUTION_S:
        with write_session(factory) as s:
            s.execute(update(UiSession).where(UiSession.id == sess.id).values(last_seen_at=now))
            s.commit()
    record_use(factory, rec)
    return principal


def user_from_request(request: Request) -> UiUser:
    """The caller of a dashboard request (raises LoginRequiredError)."""
    token = request.cookies.get(KEY_COOKIE)
    if not token:
        raise LoginRequiredError()
    principal = session_principal(request.app.state.sessionmaker, request.app.state.settings, token)
    request.state.principal = principal
    user = UiUser(principal=principal, csrf=csrf_token(token))
    try:
        scopes.check_path(principal, request.path_params)
    except ServiceError as exc:
        raise PageError(exc, user) from None
    return user


def _secure(request: Request) -> bool:
    return request.url.scheme == "https"


def set_key_cookie(response: Response, request: Request, token: str) -> None:
    """The session cookie (gone when the browser closes), only sent to /ui."""
    response.set_cookie(
        KEY_COOKIE,
        token,
        path=COOKIE_PATH,
        httponly=True,
        samesite="strict",
        secure=_secure(request),
    )


def set_login_cookie(response: Response, request: Request, token: str) -> None:
    response.set_cookie(
        LOGIN_COOKIE,
        token,
        max_age=1800,
        path=COOKIE_PATH,
        httponly=True,
        samesite="strict",
        secure=_secure(request),
    )


def clear_cookies(
    response: Response, request: Request, names: tuple[str, ...] = (KEY_COOKIE, LOGIN_COOKIE)
) -> None:
    for name in names:
        response.delete_cookie(
            name, path=COOKIE_PATH, httponly=True, samesite="strict", secure=_secure(request)
        )


async def read_form(request: Request) -> dict[str, str]:
    """An ``application/x-www-form-urlencoded`` body (first value of each field), at most
    MAX_FORM_BYTES."""
    body = b""
    async for chunk in request.stream():
        body += chunk
        if len(body) > MAX_FORM_BYTES:
            raise FormTooLargeError()
    pairs = parse_qs(body.decode("utf-8", "replace"), keep_blank_values=True)
    return {k: v[0] for k, v in pairs.items() if v}
