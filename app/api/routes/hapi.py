"""HAPI 3.1 at ``/hapi`` (outside ``/api/v1``): capabilities, about, catalog, info, data.

The API key goes as ``Authorization: Bearer <key>`` or, for clients that cannot send headers
(``hapiclient``), in the path: ``/hapi/key/{api_key}/catalog`` etc. (the request log shows
``/hapi/key/***/...``). ``capabilities`` and ``about`` answer without a key. Errors answer
with HTTP 4xx/5xx and a HAPI JSON body ``{"HAPI", "status": {"code", "message"}}``; query
parameters are read here, not by FastAPI, so that every bad request gets its HAPI code.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse

from app import __version__
from app.errors import ServiceError, UnauthorizedError
from app.products import hapi as encode
from app.services import corrected as corr_svc
from app.services import hapi as svc
from app.services.auth import Principal, authenticate

router = APIRouter(prefix="/hapi", tags=["hapi"])
_log = logging.getLogger("magbias.api")

Handler = Callable[[Request, Principal | None], Response]


def _bearer(request: Request) -> str | None:
    scheme, _, cred = request.headers.get("authorization", "").partition(" ")
    return (cred.strip() or None) if scheme.lower() == "bearer" else None


def _principal(request: Request, api_key: str | None) -> Principal:
    with request.app.state.sessionmaker() as session:
        principal = authenticate(session, api_key or _bearer(request))
    request.state.principal = principal
    return principal


def _error(
    code: int, detail: str, http_status: int, headers: dict[str, str] | None = None
) -> Response:
    return JSONResponse(svc.envelope(code, detail), status_code=http_status, headers=headers)


def _respond(handler: Handler, request: Request, api_key: str | None, needs_key: bool) -> Response:
    try:
        principal = _principal(request, api_key) if needs_key else None
        return handler(request, principal)
    except svc.HapiError as exc:
        return _error(exc.code, exc.detail, exc.http_status)
    except UnauthorizedError as exc:
        return _error(1400, exc.detail, 401, {"WWW-Authenticate": "Bearer"})
    except ServiceError as exc:
        return _error(1400 if exc.status < 500 else 1500, exc.detail, exc.status)
    except Exception:
        _log.exception("HAPI %s failed", handler.__name__)
        return _error(1500, "an unexpected error occurred", 500)


def _endpoints(handler: Handler, needs_key: bool) -> tuple[Callable[..., Response], ...]:
    """The endpoint with the key in the header and the one with the key in the path."""

    def with_header(request: Request) -> Response:
        return _respond(handler, request, None, needs_key)

    def with_path_key(request: Request, api_key: str) -> Response:
        return _respond(handler, request, api_key, needs_key)

    with_header.__name__ = f"hapi_{handler.__name__}"
    with_path_key.__name__ = f"hapi_{handler.__name__}_key_in_path"
    return with_header, with_path_key


def capabilities(request: Request, _: Principal | None) -> Response:
    svc.check_query_names(request.query_params, set())
    return JSONResponse(svc.envelope(outputFormats=list(svc.FORMATS)))


def about(request: Request, _: Principal | None) -> Response:
    svc.check_query_names(request.query_params, set())
    return JSONResponse(
        svc.envelope(
            id="magbias",
            title="magbias: magnetometer raw and bias-corrected fields, applied biases",
            contact="the operator of this magbias service",
            description=f"magbias {__version__}; datasets NAME/mag_raw, NAME/mag_corrected, "
            "NAME/bias per spacecraft; vectors in the magnetometer frame, nT",
        )
    )


def catalog(request: Request, principal: Principal | None) -> Response:
    svc.check_query_names(request.query_params, set())
    with request.app.state.sessionmaker() as session:
        items = [
            {"id": ds.id, "title": f"{ds.spacecraft_name}: {svc.TITLES[ds.kind]}"}
            for ds in svc.datasets(session, principal)
        ]
    return JSONResponse(svc.envelope(catalog=items))


def info(request: Request, principal: Principal | None) -> Response:
    query = request.query_params
    svc.check_query_names(query, {"dataset", "id", "parameters"})
    with request.app.state.sessionmaker() as session:
        ds = svc.dataset_of(session, principal, query)
    params = svc.select_parameters(ds.kind, query.get("parameters"))
    return JSONResponse(svc.info(ds, params))


def data(request: Request, principal: Principal | None) -> Response:
    factory = request.app.state.sessionmaker
    with factory() as session:
        req = svc.data_request(session, principal, request.query_params)
        plan = svc.plan(session, req)
    header: dict[str, Any] | None = None
    corrected = req.dataset.kind != "mag_raw"
    if req.header or req.format == "json":
        # stop is exclusive: a pass that starts at stop holds no record
        code = 1200 if any(a < req.stop_unix for _, a, _ in plan.passes) else 1201
        header = {**svc.info(req.dataset, req.parameters), "status": svc.status(code)}
        if corrected:
            header["x_magbias_applied"] = corr_svc.applied_meta(plan)
    body = encode.stream(req.format, svc.iter_columns(factory, plan, req), req.parameters, header)
    headers = {"Cache-Control": "no-store"}
    if corrected:
        headers.update(corr_svc.applied_headers(plan))
    return StreamingResponse(body, media_type=encode.MEDIA_TYPES[req.format], headers=headers)


_DOC = {
    "capabilities": "HAPI capabilities: the output formats (csv, binary, json). No key needed.",
    "about": "HAPI about: this server. No key needed.",
    "catalog": "HAPI catalog: the datasets the key may see (NAME/mag_raw, NAME/mag_corrected, "
    "NAME/bias per spacecraft). Role: viewer.",
    "info": "HAPI info of `dataset` (optional `parameters`). Role: viewer.",
    "data": "HAPI data: `dataset`, `start` (inclusive), `stop` (exclusive), optional "
    "`parameters`, `format` (csv, binary, json), `include=header`. Errors are HAPI status "
    "JSON (1400-1411, 1500), not problem+json. Role: viewer.",
}

_OK = {"code": 1200, "message": "OK"}
_EXAMPLES: dict[str, dict[str, Any]] = {
    "capabilities": {"HAPI": "3.1", "status": _OK, "outputFormats": ["csv", "binary", "json"]},
    "about": {"HAPI": "3.1", "status": _OK, "id": "magbias", "title": "magbias"},
    "catalog": {
        "HAPI": "3.1",
        "status": _OK,
        "catalog": [{"id": "KOMPSAT-2/mag_raw", "title": "KOMPSAT-2: raw magnetometer field"}],
    },
    "info": {
        "HAPI": "3.1",
        "status": _OK,
        "parameters": [svc.TIME_INFO, svc.PARAMETERS["mag_raw"][0].info()],
        "startDate": "2026-03-20T00:00:00.000Z",
        "stopDate": "2026-03-21T00:00:00.000Z",
    },
}
_DATA_CSV = "2026-03-20T00:00:00.000Z,-13050.113,3040.87,24401.402\n"


def _responses(name: str) -> dict[int | str, dict[str, Any]]:
    if name == "data":
        content: dict[str, Any] = {
            "text/csv": {"example": _DATA_CSV},
            "application/json": {
                "example": {
                    **_EXAMPLES["info"],
                    "format": "json",
                    "data": [["2026-03-20T00:00:00.000Z", [-13050.113, 3040.87, 24401.402]]],
                }
            },
            "application/octet-stream": {"example": "(24 ASCII bytes, 3 float64 LE) per record"},
        }
    else:
        content = {"application/json": {"example": _EXAMPLES[name]}}
    status = {
        "description": "a HAPI status object (``status.code`` 14xx: user input, 1500: server)",
        "content": {
            "application/json": {
                "example": {
                    "HAPI": "3.1",
                    "status": {"code": 1400, "message": "Bad request - user input error"},
                }
            }
        },
    }
    out: dict[int | str, dict[str, Any]] = {200: {"description": "HAPI answer", "content": content}}
    codes = (400, 401, 404) if name in ("catalog", "info", "data") else (400,)
    out.update({code: status for code in codes})
    return out


for _handler, _needs_key in (
    (capabilities, False),
    (about, False),
    (catalog, True),
    (info, True),
    (data, True),
):
    _name = _handler.__name__
    _plain, _keyed = _endpoints(_handler, _needs_key)
    router.add_api_route(
        f"/{_name}",
        _plain,
        methods=["GET"],
        summary=f"HAPI {_name}",
        description=_DOC[_name],
        responses=_responses(_name),
    )
    router.add_api_route(
        f"/key/{{api_key}}/{_name}", _keyed, methods=["GET"], include_in_schema=False
    )
