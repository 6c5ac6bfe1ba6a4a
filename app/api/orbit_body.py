"""Bodies that carry element sets: JSON (``tle`` lines or ``omm`` GP records) or a raw CCSDS
OMM (``application/xml``, or KVN as ``text/plain``)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, TypeVar

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError

from app.errors import InvalidInputError, ServiceError
from app.services import orbits
from calib_core import OmmElements

#: element-set bodies are small; a larger one is refused before it is read
MAX_ORBIT_BODY_BYTES = 16 * 1024 * 1024


M = TypeVar("M", bound=BaseModel)


class UnsupportedMediaError(ServiceError):
    status = 415
    slug = "unsupported-media-type"
    title = "Unsupported media type"


@dataclass
class OrbitBody:
    """Either a JSON object (``json``) or the element sets of a raw OMM (``omm``)."""

    json: dict[str, Any] | None
    omm: list[OmmElements] | None


async def orbit_body(request: Request) -> OrbitBody:
    ctype = request.headers.get("content-type", "application/json").split(";")[0].strip().lower()
    raw = await request.body()
    if len(raw) > MAX_ORBIT_BODY_BYTES:
        raise InvalidInputError(
            "the body is too large for element sets",
            errors=[{"field": "body", "message": f"more than {MAX_ORBIT_BODY_BYTES} bytes"}],
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InvalidInputError(
            "the body is not UTF-8", errors=[{"field": "body", "message": "not UTF-8"}]
        ) from None
    if ctype in orbits.OMM_CONTENT_TYPES:
        return OrbitBody(None, orbits.omm_from_text(text))
    if ctype != "application/json" and not ctype.endswith("+json"):
        raise UnsupportedMediaError(
            f"content type {ctype!r}: use application/json, application/xml or text/plain"
        )
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RequestValidationError(
            [{"loc": ("body",), "msg": f"JSON decode error: {exc}", "type": "json_invalid"}]
        ) from None
    if not isinstance(data, dict):
        raise RequestValidationError(
            [{"loc": ("body",), "msg": "expected a JSON object", "type": "dict_type"}]
        )
    return OrbitBody(data, None)


def validated(model: type[M], data: dict[str, Any]) -> M:
    """``data`` as ``model``, or the same 422 as a body FastAPI validated itself."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise RequestValidationError(
            [{**e, "loc": ("body", *e["loc"])} for e in exc.errors()]
        ) from None
