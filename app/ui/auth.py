"""Dashboard sign-in: the API key lives in an HttpOnly, SameSite=Strict cookie and is checked
like a Bearer key (``app.services.auth.authenticate``) on every request, so a revoked key stops
working at once.

CSRF: every state-changing form carries a token derived from the key,
HMAC-SHA256(key, "magbias-ui-csrf-v1"); a page that cannot read the cookie cannot compute it.
The login form itself is protected by a random token that is also set as a short-lived cookie
(double submit), so no other site can sign a browser in with a key of its choosing.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass
from urllib.parse import parse_qs

from fastapi import Request
from starlette.responses import Response

from app.errors import ServiceError, UnauthorizedError
from app.services import scopes
from app.services.auth import Principal, authenticate

KEY_COOKIE = "magbias_ui_key"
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


def user_from_request(request: Request) -> UiUser:
    """The caller of a dashboard request (raises LoginRequiredError)."""
    key = request.cookies.get(KEY_COOKIE)
    if not key:
        raise LoginRequiredError()
    with request.app.state.sessionmaker() as session:
        try:
            principal = authenticate(session, key)
        except UnauthorizedError as exc:
            raise LoginRequiredError(exc.detail) from None
    request.state.principal = principal
    user = UiUser(principal=principal, csrf=csrf_token(key))
    try:
        scopes.check_path(principal, request.path_params)
    except ServiceError as exc:
        raise PageError(exc, user) from None
    return user


def _secure(request: Request) -> bool:
    return request.url.scheme == "https"


def set_key_cookie(response: Response, request: Request, key: str) -> None:
    """A session cookie (gone when the browser closes), only sent to /ui."""
    response.set_cookie(
        KEY_COOKIE,
        key,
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
