"""The operator's loop routers (approvals, webhooks, events, audit) and the audit hook, added
to the app in one call."""

from __future__ import annotations

from fastapi import FastAPI

from . import approvals


def install(app: FastAPI, prefix: str) -> None:
    for r in (approvals.router,):
        app.include_router(r, prefix=prefix)
