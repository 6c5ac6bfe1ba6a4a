"""The API under property-based fuzzing (tests/fuzz_api.py): no 5xx and answers conforming
to the OpenAPI document, on SQLite and PostgreSQL, bounded to about a minute."""

from __future__ import annotations

import os
from typing import Any

from fastapi.testclient import TestClient

from app.main import create_app
from app.services.auth import create_key
from app.settings import Settings
from tests.helpers.api import bearer
from tests.helpers.factories import pass_csv, spacecraft_payload
from tests.helpers.fuzz import fuzz

#: generated requests per operation and mode (raise with MAGBIAS_FUZZ_EXAMPLES)
EXAMPLES = int(os.environ.get("MAGBIAS_FUZZ_EXAMPLES", "12"))


def seeded_app(db_url: str) -> tuple[Any, dict[str, str], int]:
    """An app with one spacecraft (id 1) holding one pass, an admin key and its id."""
    settings = Settings(
        database_url=db_url,
        demo=False,
        max_upload_bytes=1_000_000,
        upload_rate_limit="",
        estimation_rate_limit="",
    )
    app = create_app(settings)
    with app.state.sessionmaker() as s:
        rec, key = create_key(s, name="fuzz-admin", role="admin")
        admin, key_id = bearer(key), rec.id
    with TestClient(app) as c:
        sc = c.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin).json()
        r = c.post(
            f"/api/v1/spacecraft/{sc['id']}/passes",
            content=pass_csv(n=30),
            headers={**admin, "Content-Type": "text/csv"},
        )
        assert r.status_code == 201, r.text
    return app, admin, key_id


def test_fuzz_no_server_error_and_schema_conformance(db_url: str) -> None:
    app, admin, key_id = seeded_app(db_url)
    report = fuzz(app, admin, examples_per_operation=EXAMPLES, keep_key=key_id)
    assert report.cases >= 10 * EXAMPLES
    assert report.server_errors == 0, report.by_status
    assert not report.failures, "\n".join(report.failures[:30])
