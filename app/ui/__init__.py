"""The operator dashboard under ``/ui``: server-rendered HTML with inline SVG plots, one
vendored stylesheet, one small script (the live job list, ``static/live.js``) and nothing
loaded from outside the service."""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from . import oploop
from .auth import LoginRequiredError, PageError
from .routes import login_required_handler, page_error_handler, router

STATIC_DIR = Path(__file__).resolve().parent / "static"


def install(app: FastAPI) -> None:
    """Mount the dashboard routes, its static files and its sign-in redirect."""
    app.include_router(router)
    app.include_router(oploop.router)
    app.mount("/ui/static", StaticFiles(directory=STATIC_DIR), name="ui-static")
    app.add_exception_handler(LoginRequiredError, login_required_handler)
    app.add_exception_handler(PageError, page_error_handler)
