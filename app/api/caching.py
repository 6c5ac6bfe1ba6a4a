"""Conditional GET for cheap polling: entity tags, ``Cache-Control`` and 304 on a matching
``If-None-Match`` (RFC 9110 §13.1.2, weak comparison), and JSON rendered straight from plain
data in the bytes the response models would give."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from typing import Any

from fastapi import Request, Response
from pydantic import BaseModel
from pydantic_core import to_json

#: clients may keep the answer but must revalidate it; private: answers depend on the key
CACHE_CONTROL = "private, no-cache"


def entity_tag(*parts: object) -> str:
    """A strong entity tag of these parts (their ``repr``)."""
    digest = hashlib.blake2b(repr(parts).encode(), digest_size=12).hexdigest()
    return f'"{digest}"'


def _matches(if_none_match: str | None, etag: str) -> bool:
    if not if_none_match:
        return False
    if if_none_match.strip() == "*":
        return True
    opaque = etag.removeprefix("W/")
    return any(t.strip().removeprefix("W/") == opaque for t in if_none_match.split(","))


def conditional(
    request: Request,
    etag: str,
    render: Callable[[], Response],
    headers: dict[str, str] | None = None,
) -> Response:
    """304 (no body) when the request's ``If-None-Match`` names ``etag``, else ``render()``;
    both carry ``ETag`` and ``Cache-Control`` (and ``headers``)."""
    extra = {"ETag": etag, "Cache-Control": CACHE_CONTROL, **(headers or {})}
    if _matches(request.headers.get("if-none-match"), etag):
        return Response(status_code=304, headers=extra)
    resp = render()
    resp.headers.update(extra)
    return resp


def model_ordered(model: type[BaseModel], doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` with the model's fields first, in declaration order, then the other keys in
    their order: the order in which the model serialises (extra fields last)."""
    fields = [k for k in model.model_fields if k in doc]
    return {**{k: doc[k] for k in fields}, **{k: v for k, v in doc.items() if k not in fields}}


def json_response(content: Any) -> Response:
    """``content`` (JSON data: dicts, lists, str, int, float, bool, None) rendered by
    pydantic's serialiser, which the response models use."""
    return Response(to_json(content), media_type="application/json")
