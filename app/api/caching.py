"""Conditional GET for cheap polling: entity tags, ``Cache-Control`` and 304 on a matching
``If-None-Match`` (RFC 9110 §13.1.2, weak comparison), and JSON rendered straight from plain
data in the bytes the response models would give."""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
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


class RenderedCache:
    """Rendered answers by entity tag, least recently used first out, at most ``max_bytes``
    in all. The tag is computed from the stored data's version (as for ``If-None-Match``),
    so a hit is exactly the answer a fresh rendering would give: a client polling without
    ``If-None-Match`` costs the version query, not the rendering."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._items: OrderedDict[str, tuple[bytes, Any]] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def get_or_render(
        self, etag: str, render: Callable[[], tuple[bytes, Any]]
    ) -> tuple[bytes, Any]:
        """``(body, extra)`` for ``etag``: cached, else ``render()`` (kept if it fits)."""
        with self._lock:
            hit = self._items.get(etag)
            if hit is not None:
                self._items.move_to_end(etag)
                return hit
        out = render()
        size = len(out[0])
        if size > self.max_bytes // 4:
            return out
        with self._lock:
            if etag not in self._items:
                self._items[etag] = out
                self._bytes += size
            while self._bytes > self.max_bytes:
                _, (body, _) = self._items.popitem(last=False)
                self._bytes -= len(body)
        return out


#: rendered answers kept per app (by entity tag), in bytes
RENDERED_CACHE_BYTES = 64 << 20


def rendered_cache(request: Request) -> RenderedCache:
    """The app's cache of rendered answers (one per app, made by ``create_app``: the tags
    are per database)."""
    cache: RenderedCache = request.app.state.rendered_cache
    return cache
