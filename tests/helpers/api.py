"""HTTP helpers: bearer headers, problem+json checks, table counts."""

from __future__ import annotations

from typing import Any

import httpx
from fastapi import FastAPI
from sqlalchemy import text


def bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


def problem_of(resp: httpx.Response, status: int) -> dict[str, Any]:
    """Assert a problem+json answer with this status; return its body."""
    assert resp.status_code == status, resp.text
    assert resp.headers["content-type"].startswith("application/problem+json"), resp.headers
    body: dict[str, Any] = resp.json()
    assert body["status"] == status
    assert body["title"] and body["detail"] and body["type"]
    return body


def table_counts(app: FastAPI) -> dict[str, int]:
    with app.state.sessionmaker() as s:
        return {
            t: int(s.execute(text(f"SELECT count(*) FROM {t}")).scalar_one())
            for t in ("spacecraft", "tles", "passes", "pass_data")
        }
