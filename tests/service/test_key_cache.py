"""The per-process key cache (app.services.auth.KeyCache): a key revoked through this process
is refused at the next request; one revoked by another process within ``auth_cache_s``; a
cached key needs no query; unknown keys are never cached; last use is still recorded; the
request session is closed also when the endpoint fails."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import event, update

from app.db.models import ApiKey
from app.db.session import write_session
from app.db.types import utcnow
from app.main import create_app
from app.services.auth import KeyCache, create_key
from app.settings import Settings
from tests.helpers.api import bearer, problem_of

API = "/api/v1"


def _app(db_url: str, cache_s: float) -> FastAPI:
    return create_app(Settings(database_url=db_url, demo=False, auth_cache_s=cache_s))


def _key(app: FastAPI, role: str, name: str) -> tuple[int, str]:
    with app.state.sessionmaker() as s:
        rec, key = create_key(s, name=name, role=role)
    return rec.id, key


def _revoke_elsewhere(app: FastAPI, key_id: int) -> None:
    """What another process does: set ``revoked_at`` in the database, nothing in this one."""
    with write_session(app.state.sessionmaker) as s:
        s.execute(update(ApiKey).where(ApiKey.id == key_id).values(revoked_at=utcnow()))
        s.commit()


@contextmanager
def _statements(app: FastAPI) -> Iterator[list[str]]:
    seen: list[str] = []

    def count(_c: object, _cur: object, statement: str, *_a: object) -> None:
        seen.append(statement)

    event.listen(app.state.engine, "before_cursor_execute", count)
    try:
        yield seen
    finally:
        event.remove(app.state.engine, "before_cursor_execute", count)


def test_a_key_revoked_over_http_is_refused_at_once(db_url: str) -> None:
    app = _app(db_url, 30.0)
    _, admin = _key(app, "admin", "admin")
    victim_id, victim = _key(app, "viewer", "victim")
    with TestClient(app) as c:
        assert c.get(f"{API}/spacecraft", headers=bearer(victim)).status_code == 200  # cached
        assert c.get(f"{API}/spacecraft", headers=bearer(victim)).status_code == 200
        assert c.delete(f"{API}/keys/{victim_id}", headers=bearer(admin)).status_code == 200
        problem_of(c.get(f"{API}/spacecraft", headers=bearer(victim)), 401)
        assert c.get(f"{API}/spacecraft", headers=bearer(admin)).status_code == 200


def test_a_key_revoked_by_another_process_is_refused_within_the_cache_time(db_url: str) -> None:
    ttl_s = 0.5
    app = _app(db_url, ttl_s)
    victim_id, victim = _key(app, "viewer", "victim")
    with TestClient(app) as c:
        assert c.get(f"{API}/spacecraft", headers=bearer(victim)).status_code == 200
        _revoke_elsewhere(app, victim_id)
        revoked_at = time.monotonic()
        while c.get(f"{API}/spacecraft", headers=bearer(victim)).status_code == 200:
            assert time.monotonic() - revoked_at < ttl_s + 0.1, "still accepted past the TTL"
            time.sleep(0.02)
        problem_of(c.get(f"{API}/spacecraft", headers=bearer(victim)), 401)


def test_without_cache_every_request_reads_the_key(db_url: str) -> None:
    app = _app(db_url, 0.0)
    victim_id, victim = _key(app, "viewer", "victim")
    with TestClient(app) as c:
        assert c.get(f"{API}/spacecraft", headers=bearer(victim)).status_code == 200
        _revoke_elsewhere(app, victim_id)
        problem_of(c.get(f"{API}/spacecraft", headers=bearer(victim)), 401)


def test_a_cached_key_costs_no_query_and_unknown_keys_are_not_cached(db_url: str) -> None:
    app = _app(db_url, 30.0)
    with TestClient(app) as c:
        problem_of(c.get(f"{API}/spacecraft", headers=bearer("mbk_not-yet")), 401)
        _, key = _key(app, "viewer", "late")
        assert c.get(f"{API}/spacecraft", headers=bearer(key)).status_code == 200
        with _statements(app) as seen:
            assert c.get(f"{API}/spacecraft", headers=bearer(key)).status_code == 200
        assert not [q for q in seen if "api_keys" in q], seen
        with _statements(app) as seen:
            problem_of(c.get(f"{API}/spacecraft", headers=bearer(key + "x")), 401)
        assert [q for q in seen if "api_keys" in q], "an unknown key must be looked up"
        with app.state.sessionmaker() as s:
            rec = s.query(ApiKey).filter(ApiKey.name == "late").one()
            assert rec.last_used_at is not None


def test_cache_time_is_capped_by_the_last_use_resolution() -> None:
    assert KeyCache(3600.0).ttl_s == 60.0
    assert KeyCache(0.0).get("mbk_anything") is None


def test_the_request_session_is_closed_when_the_endpoint_fails(db_url: str) -> None:
    """The connection a failing request used is back in the pool when its answer is sent
    (reads and writes; the session dependency closes it also on an exception)."""
    app = _app(db_url, 2.0)
    _, admin = _key(app, "admin", "admin")
    pool = app.state.engine.pool
    with TestClient(app) as c:
        for _ in range(3):
            r = c.get(f"{API}/spacecraft/999999/bias/current", headers=bearer(admin))
            problem_of(r, 404)  # raised after the slots were read
            assert pool.checkedout() == 0
            r = c.patch(f"{API}/spacecraft/999999", json={"name": "x"}, headers=bearer(admin))
            problem_of(r, 404)
            assert pool.checkedout() == 0
        assert c.get(f"{API}/spacecraft", headers=bearer(admin)).status_code == 200
        assert pool.checkedout() == 0
