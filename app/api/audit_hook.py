"""The audit hook (pure ASGI): a successful (status < 400) POST, PUT, PATCH or DELETE is
recorded in the audit log (app.services.audit) once its answer is complete (after the
request's own transaction has ended: on SQLite one writer at a time). Only ids are kept from
the answer."""

from __future__ import annotations

import json
import logging
from typing import Any

import anyio.to_thread
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.db.session import write_session
from app.services import audit

from .middleware import route_template

_log = logging.getLogger("magbias.audit")
_WRITES = frozenset({"POST", "PUT", "PATCH", "DELETE"})
#: answers longer than this are not parsed for ids
_MAX_PARSE = 1 << 20


class AuditMiddleware:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("method") not in _WRITES:
            await self.app(scope, receive, send)
            return
        start: dict[str, Any] = {}
        body = bytearray()

        async def send_wrapper(message: Message) -> None:
            if message["type"] == "http.response.start":
                start["status"] = int(message["status"])
                headers = dict(message.get("headers") or [])
                start["json"] = b"json" in headers.get(b"content-type", b"")
            elif (
                message["type"] == "http.response.body"
                and start.get("status", 500) < 400
                and start.get("json")
                and len(body) < _MAX_PARSE
            ):
                body.extend(message.get("body", b""))
            await send(message)

        await self.app(scope, receive, send_wrapper)
        if start.get("status", 500) < 400:
            try:
                await anyio.to_thread.run_sync(self._record, scope, start["status"], bytes(body))
            except Exception as exc:  # the write happened; losing its entry must be visible
                _log.error("audit entry not recorded: %s", exc, exc_info=exc)

    @staticmethod
    def _record(scope: Scope, status: int, body: bytes) -> None:
        answer: dict[str, Any] = {}
        if body:
            try:
                parsed = json.loads(body)
            except ValueError:
                parsed = None
            if isinstance(parsed, dict):
                answer = {k: parsed[k] for k in audit.ANSWER_IDS if isinstance(parsed.get(k), int)}
        state = scope.get("state") or {}
        client = scope.get("client")
        factory = scope["app"].state.sessionmaker
        with write_session(factory) as s:
            audit.record(
                s,
                principal=state.get("principal"),
                method=str(scope.get("method")),
                route=route_template(scope),
                status=status,
                path_params=dict(scope.get("path_params") or {}),
                answer_ids=answer,
                client=f"{client[0]}" if client else None,
                request_id=state.get("request_id"),
            )
