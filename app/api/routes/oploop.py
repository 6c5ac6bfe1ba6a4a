"""The operator's loop routers (approvals, audit, webhooks, events) and the audit hook, added
to the app in one call."""

from __future__ import annotations

from fastapi import FastAPI

from app.api.audit_hook import AuditMiddleware

from . import approvals, audit, events, webhooks


def install(app: FastAPI, prefix: str) -> None:
    """Call before the request-context middleware is added (the hook runs inside it and
    reads its request id)."""
    app.add_middleware(AuditMiddleware)
    for r in (approvals.router, audit.router, webhooks.router, events.router):
        app.include_router(r, prefix=prefix)
