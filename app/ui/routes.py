"""Dashboard pages under ``/ui`` (server-rendered HTML; not part of the OpenAPI document).

- ``GET /ui/login``, ``POST /ui/login`` (form: ``key``), ``POST /ui/logout``
- ``GET /ui/fleet``: every spacecraft with its current bias, last estimate, last pass, state
- ``GET /ui/spacecraft/{id}?days=&method=``: bias history plot, passes/mode timeline, passes,
  recent jobs, and (operator, admin) the form that starts an estimation
- ``POST /ui/spacecraft/{id}/estimations`` (form: ``csrf``, ``method``): operator role
- approvals, uplinks, the audit log and the live event feed: app.ui.oploop
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote, urlsplit

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from fastapi.templating import Jinja2Templates
from starlette.concurrency import run_in_threadpool

from app import __version__
from app.db.session import write_session
from app.db.types import utcnow
from app.errors import ServiceError, UnauthorizedError
from app.ids import Id, id_query
from app.services import estimates as est_svc
from app.services import events as ev_svc
from app.services import scopes

from . import approvals_view, views
from .auth import (
    KEY_COOKIE,
    FormTooLargeError,
    LoginRequiredError,
    PageError,
    UiUser,
    clear_cookies,
    end_session,
    new_login_token,
    read_form,
    same_token,
    set_key_cookie,
    set_login_cookie,
    start_session,
    user_from_request,
)
from .auth import LOGIN_COOKIE as LOGIN_COOKIE_NAME

HERE = Path(__file__).resolve().parent
templates = Jinja2Templates(directory=str(HERE / "templates"))
templates.env.globals.update(
    fmt_time=views.fmt_time, fmt_age=views.fmt_age, fmt_nT=views.fmt_nT, version=__version__
)

router = APIRouter(prefix="/ui", include_in_schema=False)

#: applied to every dashboard answer
SECURITY_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'none'; style-src 'self'; img-src 'self' data:; form-action 'self'; "
        "script-src 'self'; connect-src 'self'; "
        "frame-ancestors 'none'; base-uri 'none'"
    ),
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}
METHODS = ("orbit_geometry", "twostep", "attitude_ls", "all")


def _user(request: Request) -> UiUser:
    return user_from_request(request)


User = Annotated[UiUser, Depends(_user)]


def page(
    request: Request,
    name: str,
    context: dict[str, Any],
    *,
    status_code: int = 200,
    user: UiUser | None = None,
) -> HTMLResponse:
    ctx = {"user": user, "now": views.fmt_time(utcnow().timestamp()), **context}
    resp = templates.TemplateResponse(request, name, ctx, status_code=status_code)
    resp.headers.update(SECURITY_HEADERS)
    return resp


def error_page(
    request: Request, status: int, title: str, detail: str, user: UiUser | None = None
) -> HTMLResponse:
    return page(
        request,
        "error.html",
        {"title": title, "status": status, "detail": detail},
        status_code=status,
        user=user,
    )


def redirect(url: str) -> RedirectResponse:
    resp = RedirectResponse(url, status_code=303)
    resp.headers.update(SECURITY_HEADERS)
    return resp


def safe_next(target: str | None) -> str:
    """Only a path inside the dashboard (no scheme, host or ``//``) is followed after login."""
    default = "/ui/fleet"
    if not target:
        return default
    parts = urlsplit(target)
    if parts.scheme or parts.netloc or not parts.path.startswith("/ui/") or "\\" in target:
        return default
    if target.startswith("//") or parts.path.startswith("/ui/login"):
        return default
    return target


async def login_required_handler(request: Request, exc: Exception) -> Response:
    """Installed for LoginRequiredError (see app.ui.install)."""
    reason = exc.reason if isinstance(exc, LoginRequiredError) else ""
    if request.method in ("GET", "HEAD"):
        target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
        resp: Response = redirect(f"/ui/login?next={quote(target, safe='')}")
    else:
        resp = error_page(
            request, 401, "Sign-in required", reason or "sign in with an API key first"
        )
    if request.cookies.get(KEY_COOKIE):
        clear_cookies(resp, request)
    return resp


async def page_error_handler(request: Request, exc: Exception) -> Response:
    """Installed for PageError (see app.ui.install)."""
    assert isinstance(exc, PageError)
    e = exc.error
    return error_page(request, e.status, e.title, e.detail, exc.user)


@router.get("", response_class=HTMLResponse)
@router.get("/", response_class=HTMLResponse)
def index() -> Response:
    return redirect("/ui/fleet")


@router.get("/login", response_class=HTMLResponse)
def login_form(request: Request, next: str | None = None) -> Response:
    try:
        user_from_request(request)
        return redirect(safe_next(next))
    except LoginRequiredError:
        pass
    token = new_login_token()
    resp = page(request, "login.html", {"token": token, "next": safe_next(next), "error": None})
    set_login_cookie(resp, request, token)
    return resp


@router.post("/login", response_class=HTMLResponse)
async def login(request: Request) -> Response:
    try:
        form = await read_form(request)
    except FormTooLargeError:
        return error_page(request, 413, "Form too large", "the login form is limited to 16 KiB")
    nxt = safe_next(form.get("next"))
    if not same_token(form.get("token"), request.cookies.get(LOGIN_COOKIE_NAME)):
        token = new_login_token()
        resp = page(
            request,
            "login.html",
            {
                "token": token,
                "next": nxt,
                "error": "the sign-in form expired; please enter the key again",
            },
            status_code=400,
        )
        set_login_cookie(resp, request, token)
        return resp
    key = form.get("key", "").strip()

    def sign_in() -> tuple[str | None, str | None]:
        try:
            return start_session(
                request.app.state.sessionmaker, request.app.state.settings, key
            ), None
        except UnauthorizedError as exc:
            return None, exc.detail

    signed_in: tuple[str | None, str | None] = await run_in_threadpool(sign_in)
    session_token, problem = signed_in
    if session_token is None:
        token = new_login_token()
        resp = page(
            request,
            "login.html",
            {"token": token, "next": nxt, "error": problem},
            status_code=401,
        )
        set_login_cookie(resp, request, token)
        return resp
    ok = redirect(nxt)
    clear_cookies(ok, request, (LOGIN_COOKIE_NAME,))
    set_key_cookie(ok, request, session_token)
    return ok


@router.post("/logout", response_class=HTMLResponse)
async def logout(request: Request, user: User) -> Response:
    try:
        form = await read_form(request)
    except FormTooLargeError:
        return error_page(request, 413, "Form too large", "forms are limited to 16 KiB", user)
    if not same_token(form.get("csrf"), user.csrf):
        return error_page(request, 403, "Forbidden", "invalid CSRF token", user)
    await run_in_threadpool(
        end_session, request.app.state.sessionmaker, request.cookies.get(KEY_COOKIE, "")
    )
    resp = redirect("/ui/login")
    clear_cookies(resp, request)
    return resp


@router.get("/fleet", response_class=HTMLResponse)
def fleet_page(request: Request, user: User) -> Response:
    with request.app.state.sessionmaker() as s:
        rows = views.fleet(s, only=scopes.limit(user.principal))
    now = utcnow().timestamp()
    return page(request, "fleet.html", {"rows": rows, "now_unix": now}, user=user)


@router.get("/spacecraft/{spacecraft_id}", response_class=HTMLResponse)
def spacecraft_view(
    request: Request,
    spacecraft_id: Id,
    user: User,
    days: Annotated[int | None, Query(ge=1, le=3660)] = None,
    method: Annotated[str | None, Query()] = None,
    job: Annotated[int | None, id_query("the job just queued")] = None,
) -> Response:
    if method in ("", "any"):
        method = None
    if method is not None and method not in METHODS[:3]:
        return error_page(request, 422, "Invalid input", f"unknown method {method!r}", user)
    try:
        with request.app.state.sessionmaker() as s:
            # the live job list resumes the event stream here: nothing between is missed
            events_after = ev_svc.last_id(s)
            data = views.spacecraft_page(s, spacecraft_id, days=days, method=method)
            op = approvals_view.operator_view(s, spacecraft_id)
    except ServiceError as exc:
        return error_page(request, exc.status, exc.title, exc.detail, user)
    return page(
        request,
        "spacecraft.html",
        {
            "sc": data,
            "op": op,
            "window_choices": views.WINDOW_DAYS,
            "methods": METHODS,
            "queued_job": job,
            "events_after": events_after,
            "now_unix": utcnow().timestamp(),
        },
        user=user,
    )


@router.post("/spacecraft/{spacecraft_id}/estimations", response_class=HTMLResponse)
async def start_estimation(request: Request, spacecraft_id: Id, user: User) -> Response:
    try:
        form = await read_form(request)
    except FormTooLargeError:
        return error_page(request, 413, "Form too large", "forms are limited to 16 KiB", user)
    if not same_token(form.get("csrf"), user.csrf):
        return error_page(request, 403, "Forbidden", "invalid CSRF token; reload the page", user)
    if not user.can_operate:
        return error_page(
            request,
            403,
            "Forbidden",
            f"starting an estimation needs the 'operator' role; key {user.principal.name!r} "
            f"has {user.principal.role!r}",
            user,
        )
    method = form.get("method") or None
    if method is not None and method not in METHODS:
        return error_page(request, 422, "Invalid input", f"unknown method {method!r}", user)
    settings = request.app.state.settings

    def submit() -> int:
        with write_session(request.app.state.sessionmaker) as s:
            job = est_svc.submit_estimation(
                s,
                spacecraft_id,
                method=method,
                from_unix=None,
                to_unix=None,
                config_patch=None,
                max_attempts=settings.job_max_attempts,
            )
            return int(job.id)

    try:
        job_id = await run_in_threadpool(submit)
    except ServiceError as exc:
        return error_page(request, exc.status, exc.title, exc.detail, user)
    return redirect(f"/ui/spacecraft/{spacecraft_id}?job={job_id}#jobs")
