"""Dashboard sessions are server-side: the cookie is a random token (stored hashed), never the
key; a session ends on sign-out, on revocation of its key, at expiry and after idling."""

from __future__ import annotations

import datetime as dt

from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import update

from app.db.models import ApiKey, UiSession
from app.db.session import write_session
from app.services.auth import hash_key, revoke_key
from app.ui.auth import KEY_COOKIE
from tests.helpers.api import bearer
from tests.service.test_ui_pages import csrf_of, login


def _signed_in(client: TestClient, key: str) -> str:
    assert login(client, key).status_code == 303
    token = client.cookies.get(KEY_COOKIE)
    assert token
    assert client.get("/ui/fleet", follow_redirects=False).status_code == 200
    return str(token)


def _is_login_redirect(client: TestClient, token: str) -> bool:
    client.cookies.set(KEY_COOKIE, token, path="/ui")
    r = client.get("/ui/fleet", follow_redirects=False)
    return r.status_code == 303 and r.headers["location"].startswith("/ui/login")


def test_cookie_is_a_random_token_stored_hashed(
    app: FastAPI, client: TestClient, keys: dict[str, str]
) -> None:
    token = _signed_in(client, keys["viewer"])
    assert keys["viewer"] not in token and len(token) >= 40
    with app.state.sessionmaker() as s:
        (row,) = s.query(UiSession).all()
        assert row.token_sha256 == hash_key(token) and token not in row.token_sha256
    # the token is no API key
    assert client.get("/api/v1/spacecraft", headers=bearer(token)).status_code == 401


def test_sign_out_ends_the_session_for_a_stolen_cookie(
    client: TestClient, keys: dict[str, str]
) -> None:
    token = _signed_in(client, keys["viewer"])
    fleet = client.get("/ui/fleet")
    out = client.post("/ui/logout", data={"csrf": csrf_of(fleet.text)}, follow_redirects=False)
    assert out.status_code == 303
    assert _is_login_redirect(client, token)  # replaying the old cookie does not work


def test_revoking_the_key_ends_its_sessions(
    app: FastAPI, client: TestClient, keys: dict[str, str]
) -> None:
    token = _signed_in(client, keys["operator"])
    with write_session(app.state.sessionmaker) as s:
        (op,) = s.query(ApiKey).filter(ApiKey.name == "test-operator").all()
        revoke_key(s, op.id)
        (row,) = s.query(UiSession).all()
        assert row.ended_at is not None
    assert _is_login_redirect(client, token)


def _age(app: FastAPI, **delta: dt.timedelta) -> None:
    with write_session(app.state.sessionmaker) as s:
        (row,) = s.query(UiSession).all()
        values = {k: getattr(row, k) - d for k, d in delta.items()}
        s.execute(update(UiSession).values(**values))
        s.commit()


def test_idle_session_expires(app: FastAPI, client: TestClient, keys: dict[str, str]) -> None:
    token = _signed_in(client, keys["viewer"])
    idle = dt.timedelta(seconds=app.state.settings.ui_session_idle_s)
    _age(app, last_seen_at=idle / 2)
    assert client.get("/ui/fleet", follow_redirects=False).status_code == 200  # renews
    with app.state.sessionmaker() as s:
        (row,) = s.query(UiSession).all()
        assert (dt.datetime.now(dt.UTC) - row.last_seen_at).total_seconds() < 5
    _age(app, last_seen_at=idle + dt.timedelta(seconds=1))
    assert _is_login_redirect(client, token)


def test_session_expires_however_active(
    app: FastAPI, client: TestClient, keys: dict[str, str]
) -> None:
    token = _signed_in(client, keys["viewer"])
    with app.state.sessionmaker() as s:
        (row,) = s.query(UiSession).all()
        ttl = (row.expires_at - row.created_at).total_seconds()
    assert ttl == app.state.settings.ui_session_ttl_s
    _age(app, expires_at=dt.timedelta(seconds=ttl + 1))
    assert _is_login_redirect(client, token)
