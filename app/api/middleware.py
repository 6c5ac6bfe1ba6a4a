"""Request context (pure ASGI): request id (``X-Request-ID`` echoed or generated), one
structured log line per request and the HTTP metrics; and ``Connection: close`` on an error
answer sent before the request body was read to its end (the server cannot reuse such a
connection without reading the rest, so clients are told instead of finding a reset)."""

from __future__ import annotations

import logging
import re
import time
import uuid
from typing import Any

from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app import metrics

_log = logging.getLogger("magbias.access")
_VALID_ID = re.compile(r"^[A-Za-z0-9._:\-]{1,128}$")
#: an API key in a path (``/hapi/key/{api_key}/...``, for HAPI clients that cannot send headers)
_KEY_IN_PATH = re.compile(r"(/hapi/key/)[^/?#\s\"]+")


def redact(text: str) -> str:
    """``text`` with any API key in a HAPI path replaced by ``***``."""
    return _KEY_IN_PATH.sub(r"\1***", text)


class RedactKeyFilter(logging.Filter):
    """Redacts API keys in paths from a record's message and arguments (uvicorn's access log
    passes the path as an argument)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        return True


def install_redaction(logger_name: str = "uvicorn.access") -> None:
    """Add :class:`RedactKeyFilter` to ``logger_name`` once."""
    lg = logging.getLogger(logger_name)
    if not any(isinstance(f, RedactKeyFilter) for f in lg.filters):
        lg.addFilter(RedactKeyFilter())


def route_template(scope: Scope) -> str:
    """The full route template of a matched request (``/api/v1/spacecraft/{spacecraft_id}``),
    ``unmatched`` otherwise.

    ``scope["route"].path`` is the template relative to where its router was included; the
    include prefix is the leading part of the actual path (path parameters hold no ``/``).
    """
    route: Any = scope.get("route")
    tpl = getattr(route, "path", None)
    if not tpl:
        # plain Starlette routes (the docs pages) have no parameters: the path is the template
        return str(scope.get("path", "")) if "endpoint" in scope else "unmatched"
    parts = str(scope.get("path", "")).split("/")
    keep = len(parts) - tpl.count("/")
    prefix = "/".join(parts[:keep]) if keep > 0 else ""
    return prefix + str(tpl)


def _has_body(scope: Scope) -> bool:
    for k, v in scope.get("headers", ()):
        if k == b"transfer-encoding" or (k == b"content-length" and v.strip() not in (b"0", b"")):
            return True
    return False


class RequestContextMiddleware:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        install_redaction()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        rid = ""
        for k, v in scope.get("headers", ()):
            if k == b"x-request-id":
                rid = v.decode("latin-1")
                break
        if not _VALID_ID.match(rid):
            rid = uuid.uuid4().hex
        scope.setdefault("state", {})["request_id"] = rid
        status = [500]
        body_done = [not _has_body(scope)]

        async def receive_wrapper() -> Message:
            message = await receive()
            kind = message["type"]
            if kind == "http.disconnect" or (
                kind == "http.request" and not message.get("more_body", False)
            ):
                body_done[0] = True
            return message

        async def send_wrapper(message: Message) -> None:
            if message["type"] == "http.response.start":
                status[0] = int(message["status"])
                headers = MutableHeaders(scope=message)
                headers.append("X-Request-ID", rid)
                if status[0] >= 400 and not body_done[0] and "connection" not in headers:
                    headers["Connection"] = "close"
            await send(message)

        try:
            await self.app(scope, receive_wrapper, send_wrapper)
        finally:
            duration = time.perf_counter() - start
            template = route_template(scope)
            method = scope.get("method", "")
            metrics.observe_request(method, template, status[0], duration)
            if _log.isEnabledFor(logging.INFO):
                _access_log(scope, method, template, status[0], duration, rid)


def _access_log(
    scope: Scope, method: str, template: str, status: int, duration: float, rid: str
) -> None:
    principal = scope.get("state", {}).get("principal")
    _log.info(
        "%s %s %d",
        method,
        template,
        status,
        extra={
            "method": method,
            "route": template,
            "path": redact(str(scope.get("path", ""))),
            "status": status,
            "duration_ms": round(duration * 1000.0, 3),
            "request_id": rid,
            "key": getattr(principal, "name", None),
        },
    )
