"""Every 4xx/5xx answer as ``application/problem+json`` (RFC 9457) — the one error handler.

Members: ``type`` (``urn:magbias:problem:<slug>``, or ``about:blank`` for plain HTTP errors),
``title``, ``status``, ``detail``, plus ``errors``: ``[{row, line, column, message}]`` for an
invalid pass, ``[{field, message}]`` for an invalid request.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy import exc as sa_exc
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from app.errors import ServiceError, UnavailableError

PROBLEM_MEDIA_TYPE = "application/problem+json"
_log = logging.getLogger("magbias.api")


class ProblemResponse(JSONResponse):
    media_type = PROBLEM_MEDIA_TYPE


def problem(
    status: int,
    title: str,
    detail: str,
    *,
    slug: str | None = None,
    headers: dict[str, str] | None = None,
    **extra: Any,
) -> ProblemResponse:
    body: dict[str, Any] = {
        "type": f"urn:magbias:problem:{slug}" if slug else "about:blank",
        "title": title,
        "status": status,
        "detail": detail,
    }
    body.update(extra)
    return ProblemResponse(body, status_code=status, headers=headers)


def _field(loc: tuple[Any, ...] | list[Any]) -> str:
    return ".".join(str(p) for p in loc)


def service_error_response(exc: ServiceError) -> ProblemResponse:
    return problem(
        exc.status, exc.title, exc.detail, slug=exc.slug, headers=exc.headers or None, **exc.extra
    )


async def _service_error(_request: Request, exc: Exception) -> ProblemResponse:
    assert isinstance(exc, ServiceError)
    return service_error_response(exc)


async def validation_error_response(_request: Request, exc: Exception) -> ProblemResponse:
    assert isinstance(exc, RequestValidationError)
    errors = [
        {"field": _field(e.get("loc", ())), "message": e.get("msg", "")} for e in exc.errors()
    ]
    detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors) or "invalid request"
    return problem(422, "Invalid request", detail, slug="invalid-request", errors=errors)


_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")


def allowed_methods(request: Request) -> list[str]:
    """Every method some route of the app answers at the request's path."""
    routes = request.app.router.routes
    allowed = []
    for method in _METHODS:
        scope = {**request.scope, "method": method}
        if any(route.matches(scope)[0] == Match.FULL for route in routes):
            allowed.append(method)
    return allowed


async def http_error_response(request: Request, exc: Exception) -> ProblemResponse:
    assert isinstance(exc, StarletteHTTPException)
    from http import HTTPStatus

    try:
        title = HTTPStatus(exc.status_code).phrase
    except ValueError:
        title = "Error"
    headers = dict(exc.headers) if exc.headers else {}
    if exc.status_code == 405:  # a route answers only its own methods: name all of the path's
        headers["Allow"] = ", ".join(allowed_methods(request))
    return problem(exc.status_code, title, str(exc.detail), headers=headers or None)


#: driver errors that mean the database cannot be used right now (down, restarting, refusing
#: connections, pool exhausted): 503 with Retry-After, never 500
OUTAGE_ERRORS: tuple[type[Exception], ...] = (
    sa_exc.OperationalError,
    sa_exc.InterfaceError,
    sa_exc.DisconnectionError,
    sa_exc.TimeoutError,
)


def outage_error(exc: Exception) -> UnavailableError:
    """The 503 answer to a database outage (the driver's first line as the reason)."""
    orig = getattr(exc, "orig", None)
    reason = str(orig if orig is not None else exc).strip() or type(exc).__name__
    return UnavailableError(f"database unreachable: {reason.splitlines()[0]}")


async def _outage(request: Request, exc: Exception) -> ProblemResponse:
    _log.warning("database unavailable: %s", exc.__class__.__name__)
    return await _service_error(request, outage_error(exc))


async def _unexpected(_request: Request, exc: Exception) -> ProblemResponse:
    _log.exception("unhandled error", exc_info=exc)
    return problem(500, "Internal error", "an unexpected error occurred", slug="internal-error")


def install(app: FastAPI) -> None:
    app.add_exception_handler(ServiceError, _service_error)
    app.add_exception_handler(RequestValidationError, validation_error_response)
    app.add_exception_handler(StarletteHTTPException, http_error_response)
    for cls in OUTAGE_ERRORS:
        app.add_exception_handler(cls, _outage)
    app.add_exception_handler(Exception, _unexpected)
    _document_validation_errors(app)


_RETRY_AFTER = {
    "Retry-After": {"description": "seconds to wait before retrying", "schema": {"type": "integer"}}
}


def problem_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries (problem+json with an example) for the given codes."""
    examples = {
        401: ("unauthorized", "Unauthorized", "an API key is required"),
        403: ("forbidden", "Forbidden", "this call needs the 'admin' role"),
        404: ("not-found", "Not found", "spacecraft 7 not found"),
        409: ("conflict", "Conflict", "a spacecraft named 'KOMPSAT-2' already exists (id 1)"),
        413: ("payload-too-large", "Payload too large", "the body exceeds 536870912 bytes"),
        415: ("unsupported-media-type", "Unsupported media type", "unsupported content type"),
        422: ("invalid-input", "Invalid input", "invalid configuration: config.mount: ..."),
        429: ("rate-limited", "Too many requests", "upload rate limit 60/minute reached"),
        503: ("unavailable", "Service unavailable", "database unreachable"),
    }
    out: dict[int | str, dict[str, Any]] = {}
    for c in codes:
        slug, title, detail = examples[c]
        out[c] = {
            "description": title,
            **({"headers": _RETRY_AFTER} if c in (429, 503) else {}),
            "content": {
                PROBLEM_MEDIA_TYPE: {
                    "example": {
                        "type": f"urn:magbias:problem:{slug}",
                        "title": title,
                        "status": c,
                        "detail": detail,
                    }
                }
            },
        }
    return out


def _document_validation_errors(app: FastAPI) -> None:
    """Document request-validation errors as they are answered: 422 problem+json.

    FastAPI lists its default ``HTTPValidationError`` (application/json) for every operation
    with parameters; the service answers those errors as problem+json."""
    default = app.openapi
    problem_422 = problem_responses(422)[422]
    problem_422 = {
        **problem_422,
        "content": {
            PROBLEM_MEDIA_TYPE: {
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
