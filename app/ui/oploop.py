"""The operator's loop in the dashboard: approve an estimate, record its uplink, the audit log
and the live event feed.

- ``POST /ui/spacecraft/{id}/approvals`` (form: ``csrf``, ``estimate_id``): operator role
- ``POST /ui/spacecraft/{id}/approvals/{approval_id}/uplink`` (form: ``csrf``, ``effective``,
  ``note``): operator role
- ``GET /ui/spacecraft/{id}/jobs``: the job table alone (the page's live update fetches it
  for a job not yet in it and after a reconnection; job events update the rows in place)
- ``GET /ui/audit?action=&key_id=&spacecraft_id=&from=&to=&page=``: admin role
- ``GET /ui/events``: ``GET /api/v1/events`` for the signed-in cookie (same filtering; a
  ``Last-Event-ID`` beyond ``after`` wins, so a reconnecting page resumes where it stopped)
"""

from __future__ import annotations

import math
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse, Response, StreamingResponse
from starlette.concurrency import run_in_threadpool

from app.db.queue import list_jobs
from app.db.session import write_session
from app.errors import InvalidInputError, ServiceError
from app.event_types import check_event_types
from app.ids import MAX_ID, Id
from app.services import approvals as ap_svc
from app.services import audit as audit_svc
from app.services import events as ev_svc
from app.services import scopes
from app.services import spacecraft as sc_svc
from calib_core import iso_to_unix

from . import views
from .auth import FormTooLargeError, UiUser, read_form, same_token
from .routes import SECURITY_HEADERS, User, error_page, page, redirect, templates

router = APIRouter(prefix="/ui", include_in_schema=False)

AUDIT_PAGE = 50
EVENTS_POLL_S = 0.5
EVENTS_KEEPALIVE_S = 15.0


def _form_problem(request: Request, user: UiUser, form: dict[str, str] | None) -> Response | None:
    """The error page for a form that cannot be acted on (too large, CSRF, role)."""
    if form is None:
        return error_page(request, 413, "Form too large", "forms are limited to 16 KiB", user)
    if not same_token(form.get("csrf"), user.csrf):
        return error_page(request, 403, "Forbidden", "invalid CSRF token; reload the page", user)
    if not user.can_operate:
        return error_page(
            request,
            403,
            "Forbidden",
            f"approvals and uplinks need the 'operator' role; key {user.principal.name!r} "
            f"has {user.principal.role!r}",
            user,
        )
    return None


async def _form(request: Request) -> dict[str, str] | None:
    try:
        return await read_form(request)
    except FormTooLargeError:
        return None


def _int_field(form: dict[str, str], name: str) -> int:
    try:
        value = int(form.get(name, ""))
    except ValueError:
        value = 0
    if not 1 <= value <= MAX_ID:
        raise InvalidInputError(
            f"{name} must be a positive 64-bit integer",
            errors=[{"field": f"form.{name}", "message": "a positive 64-bit integer"}],
        )
    return value


@router.post("/spacecraft/{spacecraft_id}/approvals", response_class=HTMLResponse)
async def approve(request: Request, spacecraft_id: Id, user: User) -> Response:
    form = await _form(request)
    bad = _form_problem(request, user, form)
    if bad is not None or form is None:
        return bad or error_page(request, 400, "Bad request", "no form", user)

    def run() -> int:
        est = _int_field(form, "estimate_id")
        with write_session(request.app.state.sessionmaker) as s:
            return int(ap_svc.approve(s, spacecraft_id, est, user.principal).id)

    try:
        ap_id = await run_in_threadpool(run)
    except ServiceError as exc:
        return error_page(request, exc.status, exc.title, exc.detail, user)
    return redirect(f"/ui/spacecraft/{spacecraft_id}?approved={ap_id}#approvals")


@router.post(
    "/spacecraft/{spacecraft_id}/approvals/{approval_id}/uplink", response_class=HTMLResponse
)
async def mark_uplinked(
    request: Request, spacecraft_id: Id, approval_id: Id, user: User
) -> Response:
    form = await _form(request)
    bad = _form_problem(request, user, form)
    if bad is not None or form is None:
        return bad or error_page(request, 400, "Bad request", "no form", user)

    def run() -> None:
        effective = _opt_time((form.get("effective") or "").strip(), "form.effective")
        if effective is None:
            raise InvalidInputError(
                "effective is required",
                errors=[{"field": "form.effective", "message": "ISO 8601 or Unix seconds"}],
            )
        with write_session(request.app.state.sessionmaker) as s:
            ap_svc.record_uplink(
                s,
                spacecraft_id,
                approval_id,
                effective_unix=effective,
                principal=user.principal,
                note=(form.get("note") or "").strip()[:500] or None,
            )

    try:
        await run_in_threadpool(run)
    except ServiceError as exc:
        return error_page(request, exc.status, exc.title, exc.detail, user)
    return redirect(f"/ui/spacecraft/{spacecraft_id}?uplinked={approval_id}#approvals")


@router.get("/spacecraft/{spacecraft_id}/jobs", response_class=HTMLResponse)
def jobs_fragment(request: Request, spacecraft_id: Id, user: User) -> Response:
    try:
        with request.app.state.sessionmaker() as s:
            sc_svc.get(s, spacecraft_id)
            jobs, _ = list_jobs(s, spacecraft_id=spacecraft_id, limit=views.RECENT_JOBS)
            rows = [views.job_row(j) for j in jobs]
    except ServiceError as exc:
        return error_page(request, exc.status, exc.title, exc.detail, user)
    resp = templates.TemplateResponse(request, "_jobs.html", {"jobs": rows})
    resp.headers.update(SECURITY_HEADERS)
    return resp


def _opt_time(raw: str | None, field: str) -> float | None:
    """ISO 8601 or Unix seconds (None when empty); 422 naming ``field`` otherwise."""
    if not raw:
        return None
    try:
        t = float(raw) if raw.replace(".", "", 1).isdigit() else iso_to_unix(raw)
    except ValueError:
        t = math.nan
    if not math.isfinite(t):
        raise InvalidInputError(
            f"{field} {raw!r} is not an ISO 8601 time or Unix seconds",
            errors=[{"field": field, "message": "ISO 8601 or Unix seconds"}],
        )
    return t


@router.get("/audit", response_class=HTMLResponse)
def audit_view(
    request: Request,
    user: User,
    action: Annotated[str | None, Query(max_length=100)] = None,
    key_id: Annotated[int | None, Query()] = None,
    spacecraft_id: Annotated[int | None, Query()] = None,
    from_: Annotated[str | None, Query(alias="from", max_length=40)] = None,
    to: Annotated[str | None, Query(max_length=40)] = None,
    page_no: Annotated[int, Query(alias="page", ge=1, le=100_000)] = 1,
) -> Response:
    if not user.principal.allows("admin"):
        return error_page(request, 403, "Forbidden", "the audit log needs the 'admin' role", user)
    try:
        with request.app.state.sessionmaker() as s:
            rows, total = audit_svc.query(
                s,
                from_unix=_opt_time(from_, "query.from"),
                to_unix=_opt_time(to, "query.to"),
                key_id=key_id,
                spacecraft_id=spacecraft_id,
                action=action or None,
                limit=AUDIT_PAGE,
                offset=(page_no - 1) * AUDIT_PAGE,
            )
            entries = [audit_svc.view(e) for e in rows]
    except ServiceError as exc:
        return error_page(request, exc.status, exc.title, exc.detail, user)
    filters = {"action": action or "", "key_id": key_id, "spacecraft_id": spacecraft_id}
    filters.update({"from": from_ or "", "to": to or ""})
    pages = max(1, math.ceil(total / AUDIT_PAGE))
    ctx = {"entries": entries, "total": total, "filters": filters, "page": page_no}
    return page(request, "audit.html", {**ctx, "pages": pages}, user=user)


@router.get("/events")
async def ui_events(
    request: Request,
    user: User,
    types: Annotated[list[str] | None, Query()] = None,
    after: Annotated[int | None, Query(ge=0)] = None,
) -> Response:
    try:
        wanted = check_event_types(types or [])
    except ValueError as exc:
        return error_page(request, 422, "Invalid input", str(exc), user)
    last = request.headers.get("last-event-id", "")
    if last.isdigit():
        # a reconnecting EventSource: resume after the last event it saw, which is never
        # before the page's ``after``
        after = max(after or 0, int(last))
    factory = request.app.state.sessionmaker

    def start() -> int:
        with factory() as s:
            return ev_svc.last_id(s)

    cursor = after if after is not None else await run_in_threadpool(start)
    scope = scopes.limit(user.principal)
    body = ev_svc.stream(
        factory,
        request.is_disconnected,
        cursor=cursor,
        scope=scope,
        types=wanted,
        poll_s=EVENTS_POLL_S,
        keepalive_s=EVENTS_KEEPALIVE_S,
    )
    headers = {**SECURITY_HEADERS, "Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    return StreamingResponse(body, media_type="text/event-stream", headers=headers)
