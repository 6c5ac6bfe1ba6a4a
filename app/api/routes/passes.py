"""Telemetry passes: upload (CSV, JSON, NPZ, Parquet), listing, metadata and stored samples."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Request, Response, status
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from app import metrics
from app.api.deps import (
    Operator,
    PageDep,
    SessionDep,
    SessionFactoryDep,
    SettingsDep,
    Viewer,
    rate_limited,
)
from app.api.params import parse_time
from app.api.problems import problem_responses
from app.api.schemas import PassOut
from app.errors import InvalidInputError, PayloadTooLargeError
from app.ids import Id
from app.services import passes as svc
from app.services import spacecraft as sc_svc
from app.services.upload_memory import Reservation, UploadMemoryBudget
from app.telemetry_io import memory_bound

if TYPE_CHECKING:
    from app.services.passes import BodyHasher as Hasher

router = APIRouter(prefix="/spacecraft/{spacecraft_id}/passes", tags=["passes"])
_log = logging.getLogger("magbias.ingest")

_CSV_EXAMPLE = (
    "time,bx,by,bz,mode,mtq\n"
    "2026-03-20T00:00:00.000Z,-12050.113,2240.870,25001.402,earth,0\n"
    "2026-03-20T00:00:10.000Z,-12310.520,2238.118,24890.007,earth,0\n"
)
_JSON_EXAMPLE = {
    "time": ["2026-03-20T00:00:00.000Z", "2026-03-20T00:00:10.000Z"],
    "bx": [-12050.113, -12310.52],
    "by": [2240.87, 2238.118],
    "bz": [25001.402, 24890.007],
    "mode": ["earth", "earth"],
    "mtq": [0, 0],
}
_BINARY = {"schema": {"type": "string", "format": "binary"}}
_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "description": "One pass in the format of docs/telemetry.md; the Content-Type decides.",
        "content": {
            "text/csv": {"schema": {"type": "string"}, "example": _CSV_EXAMPLE},
            "application/json": {"schema": {"type": "object"}, "example": _JSON_EXAMPLE},
            "application/x-npz": _BINARY,
            "application/vnd.apache.parquet": _BINARY,
        },
    }
}
_INVALID_PASS_EXAMPLE = {
    "type": "urn:magbias:problem:invalid-pass",
    "title": "Invalid telemetry pass",
    "status": 422,
    "detail": "row 17 (line 18), column 'by': 'abc' is not a number",
    "errors": [
        {
            "row": 17,
            "line": 18,
            "column": "by",
            "message": "row 17 (line 18), column 'by': 'abc' is not a number",
        }
    ],
}


async def read_body_chunks(
    request: Request,
    limit: int,
    reserve: Callable[[int], None] | None = None,
    hasher: Hasher | None = None,
) -> list[bytes]:
    """The request body as the chunks received, refusing (413) beyond ``limit`` bytes: from
    Content-Length before reading anything, and by counting while streaming (stops reading
    early). ``reserve`` is called with the byte count to hold memory for: the Content-Length
    before reading, else the bytes received so far as they grow (it may raise to refuse the
    body); ``hasher`` is fed every chunk as it arrives, in this thread (BLAKE3 takes about
    0.05 ms for a 256 KiB chunk, 0.012 s for 54 MB: no helper thread needed)."""
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            n = int(declared)
        except ValueError:
            raise InvalidInputError(
                "invalid Content-Length header",
                errors=[{"field": "header.content-length", "message": "not an integer"}],
            ) from None
        if n > limit:
            raise PayloadTooLargeError(
                f"the body ({n} bytes) exceeds the limit of {limit} bytes "
                "(MAGBIAS_MAX_UPLOAD_BYTES)"
            )
        if reserve is not None:
            reserve(n)
    chunks: list[bytes] = []
    total = 0
    async for chunk in request.stream():
        total += len(chunk)
        if total > limit:
            raise PayloadTooLargeError(
                f"the body exceeds the limit of {limit} bytes (MAGBIAS_MAX_UPLOAD_BYTES)"
            )
        if reserve is not None and declared is None:
            reserve(total)
        chunks.append(chunk)
        if hasher is not None:
            hasher.update(chunk)
    return chunks


async def read_body(
    request: Request,
    limit: int,
    reserve: Callable[[int], None] | None = None,
    hasher: Hasher | None = None,
) -> bytes:
    """The request body (see :func:`read_body_chunks`), joined."""
    return b"".join(await read_body_chunks(request, limit, reserve, hasher))


def _log_identical(pass_id: int, spacecraft_id: int, body_bytes: int, t0: float, t1: float) -> None:
    _log.info(
        "pass %d of spacecraft %d: identical body to the stored pass",
        pass_id,
        spacecraft_id,
        extra={
            "spacecraft_id": spacecraft_id,
            "pass_id": pass_id,
            "new_pass": False,
            "body_bytes": body_bytes,
            "read_ms": round((t1 - t0) * 1e3, 1),
            "prepare_ms": 0.0,
            "store_ms": round((time.perf_counter() - t1) * 1e3, 1),
        },
    )


def _body_reserve(held: Reservation, content_type: str) -> Callable[[int], None]:
    """Hold the parse memory bound of a body of ``n`` bytes of ``content_type``."""

    def reserve(n: int) -> None:
        held.ensure(memory_bound(content_type, n))

    return reserve


def _sensor_range(session_factory: sessionmaker[Session], spacecraft_id: int) -> float:
    with session_factory() as s:
        cfg = sc_svc.get(s, spacecraft_id).config
    return float(cfg.get("sensor_range_nT", 100_000.0))


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=PassOut,
    summary="Upload a pass",
    description=(
        "Body: CSV (`text/csv`), columnar JSON (`application/json`), NPZ (`application/x-npz`) "
        "or Parquet (`application/vnd.apache.parquet`). Every rule of docs/telemetry.md is "
        "checked; a failure answers 422 problem+json naming row, line and column, and nothing is "
        "stored. Identical content (same content hash) answers 200 with the stored pass; a "
        "pass overlapping a stored pass with different content answers 409 naming it; a body "
        "over MAGBIAS_MAX_UPLOAD_BYTES answers 413. Each upload holds its worst-case parse "
        "memory from MAGBIAS_UPLOAD_MEMORY_BYTES while it runs: when concurrent uploads hold "
        "the budget it answers 503 with `Retry-After` (nothing stored; retry), and 413 when "
        "the upload alone would exceed it. Role: operator."
    ),
    openapi_extra=_UPLOAD_BODY,
    responses={
        200: {"description": "identical content already stored", "model": PassOut},
        **problem_responses(401, 403, 404, 409, 413, 415, 429, 503),
        422: {
            "description": "invalid pass",
            "content": {"application/problem+json": {"example": _INVALID_PASS_EXAMPLE}},
        },
    },
)
async def upload_pass(
    spacecraft_id: Id,
    request: Request,
    response: Response,
    session_factory: SessionFactoryDep,
    settings: SettingsDep,
    _: Operator,
    __: Annotated[None, Depends(rate_limited("upload"))],
) -> PassOut:
    t0 = time.perf_counter()
    sensor_range_nT = await run_in_threadpool(_sensor_range, session_factory, spacecraft_id)
    content_type = request.headers.get("content-type", "")
    budget: UploadMemoryBudget = request.app.state.upload_memory
    limits: dict[str, Any] = {
        "sensor_range_nT": sensor_range_nT,
        "quaternion_tolerance": settings.quaternion_norm_tolerance,
        "max_samples": settings.max_pass_samples,
        "max_decoded_bytes": settings.max_upload_bytes,
    }
    hasher = svc.upload_hasher(content_type, **limits)
    with budget.reservation() as held:
        chunks = await read_body_chunks(
            request, settings.max_upload_bytes, _body_reserve(held, content_type), hasher
        )
        t1 = time.perf_counter()
        body_hash = hasher.hexdigest()
        same = await run_in_threadpool(
            svc.pass_by_body_hash, session_factory, spacecraft_id, body_hash
        )
        if same is not None:  # these bytes were stored before: the answer of an identical upload
            _log_identical(same.id, spacecraft_id, sum(map(len, chunks)), t0, t1)
            response.status_code = status.HTTP_200_OK
            return PassOut.of(same)
        body = await run_in_threadpool(b"".join, chunks)
        del chunks
        prepared = await run_in_threadpool(
            svc.prepare_pass,
            body,
            content_type,
            body_hash=body_hash,
            reserve=held.ensure,
            **limits,
        )
        t2 = time.perf_counter()
        size = len(body)
        del body
        p, created = await run_in_threadpool(
            svc.store_pass, session_factory, spacecraft_id, prepared
        )
        t3 = time.perf_counter()
    _log.info(
        "pass %d of spacecraft %d: %s",
        p.id,
        spacecraft_id,
        "stored" if created else "identical to the stored pass",
        extra={
            "spacecraft_id": spacecraft_id,
            "pass_id": p.id,
            "new_pass": created,
            "samples": len(prepared.telemetry),
            "body_bytes": size,
            "stored_bytes": len(prepared.blob),
            "read_ms": round((t1 - t0) * 1e3, 1),
            "prepare_ms": round((t2 - t1) * 1e3, 1),
            "store_ms": round((t3 - t2) * 1e3, 1),
        },
    )
    if created:
        metrics.record_ingest(len(prepared.telemetry))
    else:
        response.status_code = status.HTTP_200_OK
    return PassOut.of(p)


@router.get(
    "",
    response_model=list[PassOut],
    summary="List passes",
    description=(
        "Passes overlapping [from, to] (closed; ISO 8601 or Unix seconds; either may be "
        "omitted), oldest first, as a bare list; total in `X-Total-Count`. Role: viewer."
    ),
    responses=problem_responses(401, 404, 422),
)
def list_passes(
    spacecraft_id: Id,
    session: SessionDep,
    page: PageDep,
    response: Response,
    _: Viewer,
    from_: Annotated[
        str | None,
        Query(alias="from", description="ISO 8601 or Unix seconds", examples=["2026-03-20"]),
    ] = None,
    to: Annotated[
        str | None,
        Query(description="ISO 8601 or Unix seconds", examples=["1774051200"]),
    ] = None,
) -> list[PassOut]:
    rows, total = svc.list_passes(
        session,
        spacecraft_id,
        from_unix=parse_time(from_, "from"),
        to_unix=parse_time(to, "to"),
        limit=page.limit,
        offset=page.offset,
    )
    response.headers["X-Total-Count"] = str(total)
    return [PassOut.of(p) for p in rows]


@router.get(
    "/{pass_id}",
    response_model=PassOut,
    summary="Pass metadata",
    description="Role: viewer.",
    responses=problem_responses(401, 404),
)
def get_pass(spacecraft_id: Id, pass_id: Id, session: SessionDep, _: Viewer) -> PassOut:
    return PassOut.of(svc.get_pass(session, spacecraft_id, pass_id))


@router.get(
    "/{pass_id}/samples",
    summary="Stored samples of a pass",
    description=(
        "The samples as stored, in the upload format: CSV (`format=csv`, the default; exact "
        "ISO 8601 times) or columnar JSON (`format=json`, times as Unix seconds). Numbers are "
        "written with round-trip precision: re-uploading the answer is an identical upload. "
        "Role: viewer."
    ),
    responses={
        200: {
            "description": "the samples",
            "content": {"text/csv": {"example": _CSV_EXAMPLE}, "application/json": {}},
        },
        **problem_responses(401, 404, 422),
    },
)
def pass_samples(
    spacecraft_id: Id,
    pass_id: Id,
    session: SessionDep,
    _: Viewer,
    format: Annotated[Literal["csv", "json"], Query(description="csv or json")] = "csv",
) -> Response:
    tm = svc.load_pass(session, spacecraft_id, pass_id)
    if format == "json":
        return Response(svc.samples_json(tm), media_type="application/json")
    from app.telemetry_io import write_pass_csv

    try:
        body = write_pass_csv(tm, time_format="iso")
    except ValueError:  # a time with no exact ISO form: Unix seconds are always exact
        body = write_pass_csv(tm, time_format="unix")
    return Response(body, media_type="text/csv")
