"""API keys and roles: 401 without/unknown key, 403 for a role that may not (every role on
representative endpoints), key creation from the command line, bootstrap admin key."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.db.migrate import upgrade_head
from app.db.models import ApiKey
from app.db.session import make_engine, make_sessionmaker, write_session
from app.services.auth import KEY_PREFIX, ensure_bootstrap_admin, hash_key
from tests.helpers.api import bearer, problem_of
from tests.helpers.factories import TLE_ISS, spacecraft_payload

SC = "/api/v1/spacecraft"
ROLE_ORDER = ("viewer", "operator", "admin")


def _calls(sc_id: int) -> list[tuple[str, str, dict | None, str]]:
    """(method, path, json body, least role allowed)"""
    return [
        ("GET", SC, None, "viewer"),
        ("GET", f"{SC}/{sc_id}", None, "viewer"),
        ("GET", f"{SC}/{sc_id}/tles", None, "viewer"),
        ("GET", f"{SC}/{sc_id}/passes", None, "viewer"),
        ("GET", "/metrics", None, "viewer"),
        ("GET", "/api/v1/metrics", None, "viewer"),
        ("POST", f"{SC}/{sc_id}/tles", {"tle": TLE_ISS}, "operator"),
        ("POST", SC, spacecraft_payload(), "admin"),
        ("PATCH", f"{SC}/{sc_id}", {"config": {"estimation": {"per_mode": True}}}, "admin"),
        ("GET", "/api/v1/keys", None, "admin"),
        ("POST", "/api/v1/keys", {"name": "k", "role": "viewer"}, "admin"),
    ]


def test_every_role_on_representative_endpoints(client: TestClient, keys, admin) -> None:
    sc_id = client.post(SC, json=spacecraft_payload(), headers=admin).json()["id"]
    for method, path, body, least in _calls(sc_id):
        r = client.request(method, path, json=body)
        p = problem_of(r, 401)
        assert r.headers["www-authenticate"] == "Bearer", (method, path)
        assert "key" in p["detail"]
        for role in ROLE_ORDER:
            if body is not None and method == "POST" and path == SC:
                body = spacecraft_payload()  # a fresh name per allowed call
            r = client.request(method, path, json=body, headers=bearer(keys[role]))
            allowed = ROLE_ORDER.index(role) >= ROLE_ORDER.index(least)
            if allowed:
                assert r.status_code < 400, (method, path, role, r.text)
            else:
                p = problem_of(r, 403)
                assert least in p["detail"] and role in p["detail"], p


def test_pass_upload_needs_operator(client: TestClient, keys, admin) -> None:
    sc_id = client.post(SC, json=spacecraft_payload(), headers=admin).json()["id"]
    url = f"{SC}/{sc_id}/passes"
    hdr = {"Content-Type": "text/csv"}
    problem_of(client.post(url, content=b"time,bx\n", headers=hdr), 401)
    problem_of(
        client.post(url, content=b"time,bx\n", headers={**hdr, **bearer(keys["viewer"])}), 403
    )
    # the operator gets past auth: the (invalid) body is judged
    r = client.post(url, content=b"time,bx\n", headers={**hdr, **bearer(keys["operator"])})
    assert r.status_code == 422, r.text


@pytest.mark.parametrize(
    "header",
    ["Bearer mbk_not-a-key", "Basic dXNlcjpwYXNz", "Bearer", "mbk_raw-key-without-scheme"],
)
def test_unknown_or_malformed_credentials_are_401(client: TestClient, header: str) -> None:
    r = client.get(SC, headers={"Authorization": header})
    problem_of(r, 401)
    assert r.headers["www-authenticate"] == "Bearer"


def test_auth_comes_before_not_found(client: TestClient) -> None:
    problem_of(client.get(f"{SC}/12345"), 401)


def test_open_endpoints_need_no_key(client: TestClient) -> None:
    for path in (
        "/healthz",
        "/readyz",
        "/api/v1/healthz",
        "/api/v1/readyz",
        "/docs",
        "/openapi.json",
    ):
        assert client.get(path).status_code == 200, path


def test_keys_are_stored_hashed_and_revocable(client: TestClient, app, admin) -> None:
    r = client.post("/api/v1/keys", json={"name": "uploader", "role": "operator"}, headers=admin)
    assert r.status_code == 201
    created = r.json()
    key = created["key"]
    assert key.startswith(KEY_PREFIX) and len(key) >= 40
    with app.state.sessionmaker() as s:
        rec = s.get(ApiKey, created["id"])
        assert rec is not None
        assert rec.key_sha256 == hash_key(key) and key not in (rec.prefix, rec.key_sha256)
    assert "key" not in client.get("/api/v1/keys", headers=admin).json()[0]
    assert client.get(SC, headers=bearer(key)).status_code == 200
    assert client.delete(f"/api/v1/keys/{created['id']}", headers=admin).status_code == 200
    problem_of(client.get(SC, headers=bearer(key)), 401)
    problem_of(client.post("/api/v1/keys", json={"name": "x", "role": "root"}, headers=admin), 422)


def test_apikey_create_command_migrates_and_prints_key_last(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'fresh.db'}"  # not migrated yet
    env = {**os.environ, "MAGBIAS_DATABASE_URL": url}
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", "apikey", "create", "--name", "ci", "--role", "operator"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    )
    key = out.stdout.strip().splitlines()[-1]
    assert key.startswith(KEY_PREFIX)
    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as s:
            rec = s.query(ApiKey).one()
            assert (rec.name, rec.role, rec.key_sha256) == ("ci", "operator", hash_key(key))
    finally:
        engine.dispose()


def test_bootstrap_admin_key_written_once_with_mode_0600(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'b.db'}"
    upgrade_head(url)
    engine = make_engine(url)
    try:
        factory = make_sessionmaker(engine)
        path = tmp_path / "magbias-admin.key"
        with write_session(factory) as s:
            key = ensure_bootstrap_admin(s, path)
        assert key is not None and path.read_text().strip() == key
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        with write_session(factory) as s:
            assert ensure_bootstrap_admin(s, path) is None  # an admin exists now
            rec = s.query(ApiKey).one()
            assert (rec.name, rec.role) == ("bootstrap-admin", "admin")
    finally:
        engine.dispose()
