"""The caller is judged before the body; the last admin key stays; per-key rate limits; the
last use of every key is recorded."""

from __future__ import annotations

import datetime as dt
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.db.migrate import upgrade_head
from app.db.models import ApiKey
from app.db.session import make_engine, make_sessionmaker
from app.main import create_app
from app.services.auth import create_key
from app.settings import Settings
from tests.helpers import ROOT
from tests.helpers.api import bearer, problem_of
from tests.helpers.factories import pass_csv, spacecraft_payload

API = "/api/v1"
BAD_JSON = b'{"name": "x", '


@pytest.mark.parametrize(
    ("method", "path", "weak"),
    [
        ("POST", "/spacecraft", "operator"),
        ("PATCH", "/spacecraft/1", "operator"),
        ("POST", "/keys", "operator"),
        ("POST", "/spacecraft/1/estimations", "viewer"),
        ("POST", "/spacecraft/1/tles", "viewer"),
    ],
)
def test_malformed_json_without_key_or_role_is_401_or_403(
    client: TestClient, keys: dict[str, str], method: str, path: str, weak: str
) -> None:
    hdr = {"Content-Type": "application/json"}
    r = client.request(method, API + path, content=BAD_JSON, headers=hdr)
    assert problem_of(r, 401)["type"] == "urn:magbias:problem:unauthorized"
    assert r.headers["www-authenticate"] == "Bearer"
    r = client.request(
        method, API + path, content=BAD_JSON, headers={**hdr, "Authorization": "Bearer mbk_nope"}
    )
    problem_of(r, 401)
    r = client.request(method, API + path, content=BAD_JSON, headers={**hdr, **bearer(keys[weak])})
    problem_of(r, 403)
    r = client.request(
        method, API + path, content=BAD_JSON, headers={**hdr, **bearer(keys["admin"])}
    )
    problem_of(r, 422)


def _active_admins(app: FastAPI) -> list[int]:
    with app.state.sessionmaker() as s:
        return [
            k.id
            for k in s.query(ApiKey).filter(ApiKey.role == "admin", ApiKey.revoked_at.is_(None))
        ]


def test_the_last_admin_key_cannot_be_revoked(
    app: FastAPI, client: TestClient, keys: dict[str, str]
) -> None:
    (only,) = _active_admins(app)
    admin = bearer(keys["admin"])
    body = problem_of(client.delete(f"{API}/keys/{only}", headers=admin), 409)
    assert (
        body["type"] == "urn:magbias:problem:last-admin-key" and body["reason"] == "last-admin-key"
    )
    assert _active_admins(app) == [only]
    second = client.post(f"{API}/keys", json={"name": "admin-2", "role": "admin"}, headers=admin)
    assert second.status_code == 201
    assert client.delete(f"{API}/keys/{only}", headers=admin).status_code == 200
    other = bearer(second.json()["key"])
    problem_of(client.delete(f"{API}/keys/{second.json()['id']}", headers=other), 409)


def test_cli_revokes_the_last_admin_key_only_with_force(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'cli.db'}"
    upgrade_head(url)
    engine = make_engine(url)
    with make_sessionmaker(engine)() as s:
        rec, _ = create_key(s, name="only-admin", role="admin")
        key_id = rec.id
    env = {**os.environ, "MAGBIAS_DATABASE_URL": url}
    cmd = [sys.executable, "-m", "app.cli", "apikey", "revoke", str(key_id)]
    run = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 1 and "last active admin key" in run.stderr, run
    run = subprocess.run([*cmd, "--force"], env=env, cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0 and "revoked admin key" in run.stdout, run
    with make_sessionmaker(engine)() as s:
        assert s.get(ApiKey, key_id).revoked_at is not None  # type: ignore[union-attr]
    engine.dispose()


def _limited_app(db_url: str, **limits: str) -> FastAPI:
    return create_app(Settings(database_url=db_url, demo=False, **limits))


def test_uploads_are_rate_limited_per_key(db_url: str) -> None:
    app = _limited_app(db_url, upload_rate_limit="2/minute")
    with app.state.sessionmaker() as s:
        op1 = bearer(create_key(s, name="op1", role="operator")[1])
        op2 = bearer(create_key(s, name="op2", role="operator")[1])
        adm = bearer(create_key(s, name="adm", role="admin")[1])
    with TestClient(app) as client:
        sc = client.post(f"{API}/spacecraft", json=spacecraft_payload(), headers=adm).json()
        url = f"{API}/spacecraft/{sc['id']}/passes"
        hdr = {"Content-Type": "text/csv"}
        body = pass_csv(n=10)
        assert client.post(url, content=body, headers={**hdr, **op1}).status_code == 201
        assert client.post(url, content=body, headers={**hdr, **op1}).status_code == 200
        r = client.post(url, content=body, headers={**hdr, **op1})
        p = problem_of(r, 429)
        assert p["type"] == "urn:magbias:problem:rate-limited"
        assert 1 <= int(r.headers["Retry-After"]) <= 60
        # another key is not affected; reads are not limited
        assert client.post(url, content=body, headers={**hdr, **op2}).status_code == 200
        assert client.get(url, headers=op1).status_code == 200


def test_estimations_are_rate_limited_per_key(db_url: str) -> None:
    app = _limited_app(db_url, estimation_rate_limit="1/minute", upload_rate_limit="")
    with app.state.sessionmaker() as s:
        op = bearer(create_key(s, name="op", role="operator")[1])
        adm = bearer(create_key(s, name="adm", role="admin")[1])
    with TestClient(app) as client:
        sc = client.post(f"{API}/spacecraft", json=spacecraft_payload(), headers=adm).json()
        url = f"{API}/spacecraft/{sc['id']}/estimations"
        window = {"from": "2026-03-20T00:00:00Z", "to": "2026-03-21T00:00:00Z"}
        assert client.post(url, json=window, headers=op).status_code == 202
        r = client.post(url, json=window, headers=op)
        assert int(problem_of(r, 429)["retry_after_s"]) == int(r.headers["Retry-After"]) >= 1
        assert client.post(url, json=window, headers=adm).status_code == 202


def test_rate_limit_settings_are_validated() -> None:
    with pytest.raises(ValueError):
        Settings(upload_rate_limit="often")
    assert Settings(estimation_rate_limit="").estimation_rate_limit == ""


def test_last_use_of_every_key_is_recorded(
    app: FastAPI, client: TestClient, keys: dict[str, str]
) -> None:
    def last_used() -> dict[str, Any]:
        with app.state.sessionmaker() as s:
            return {k.role: k.last_used_at for k in s.query(ApiKey)}

    assert all(v is None for v in last_used().values())
    before = dt.datetime.now(dt.UTC)
    assert client.get(f"{API}/spacecraft", headers=bearer(keys["viewer"])).status_code == 200
    r = client.post(f"{API}/spacecraft", json=spacecraft_payload(), headers=bearer(keys["admin"]))
    assert r.status_code == 201
    seen = last_used()
    assert seen["operator"] is None
    assert seen["viewer"] >= before and seen["admin"] >= before


def test_undecodable_body_is_401_without_key_and_422_with_one(
    client: TestClient, keys: dict[str, str]
) -> None:
    hdr = {"Content-Type": "application/json"}
    body = b'{"name": "\xff\xfe"}'
    problem_of(client.post(f"{API}/spacecraft", content=body, headers=hdr), 401)
    r = client.post(f"{API}/spacecraft", content=body, headers={**hdr, **bearer(keys["viewer"])})
    problem_of(r, 403)
    r = client.post(f"{API}/spacecraft", content=body, headers={**hdr, **bearer(keys["admin"])})
    assert problem_of(r, 422)["errors"][0]["field"] == "body"
