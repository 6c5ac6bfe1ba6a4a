"""Keys limited to spacecraft: every spacecraft route (API and dashboard) answers 404 for any
other spacecraft, fleet lists, jobs, events and metrics show only its own."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

from app.db.session import write_session
from tests.helpers.api import bearer, problem_of
from tests.helpers.estimates import make_result, store
from tests.helpers.factories import spacecraft_payload
from tests.service.test_ui_pages import login

API = "/api/v1"


def _sc(client: TestClient, admin: dict[str, str]) -> tuple[int, str]:
    body = spacecraft_payload()
    r = client.post(API + "/spacecraft", json=body, headers=admin)
    assert r.status_code == 201, r.text
    return int(r.json()["id"]), body["name"]


def _scoped(client: TestClient, admin: dict[str, str], names: list[str], role: str) -> str:
    r = client.post(
        API + "/keys", json={"name": "scoped", "role": role, "spacecraft": names}, headers=admin
    )
    assert r.status_code == 201, r.text
    assert r.json()["spacecraft"] == sorted(names)
    return str(r.json()["key"])


def _spacecraft_routes(client: TestClient) -> list[tuple[str, str]]:
    """Every API operation with a ``{spacecraft_id}`` (from the OpenAPI document) and every
    dashboard route with one (from the dashboard's routers)."""
    from app.ui.oploop import router as oploop_router
    from app.ui.routes import router as ui_router

    out = []
    for path, ops in client.get("/openapi.json").json()["paths"].items():
        if "{spacecraft_id}" in path:
            out.extend((m.upper(), path) for m in ops)
    for r in [*ui_router.routes, *oploop_router.routes]:
        if isinstance(r, APIRoute) and "{spacecraft_id}" in r.path:
            out.extend((m, r.path) for m in sorted(r.methods - {"HEAD"}))
    return out


def _fill(path: str, sc: int) -> str:
    return re.sub(r"\{[a-z_]+\}", "1", path.replace("{spacecraft_id}", str(sc)))


@pytest.fixture
def fleet(client: TestClient, app: FastAPI, admin: dict[str, str]) -> dict[str, int | str]:
    own, own_name = _sc(client, admin)
    other, other_name = _sc(client, admin)
    with write_session(app.state.sessionmaker) as s:
        for sc in (own, other):  # an estimate each, flagged: both have alert metrics
            store(s, sc, make_result(bias=(1000, 0, 0)))
            store(s, sc, make_result(bias=(1500, 0, 0), valid_from=2e9, valid_to=2e9 + 60))
    return {"own": own, "own_name": own_name, "other": other, "other_name": other_name}


def test_every_spacecraft_route_is_404_for_other_spacecraft(
    client: TestClient, app: FastAPI, admin: dict[str, str], fleet: dict
) -> None:
    key = _scoped(client, admin, [fleet["own_name"]], "operator")
    routes = _spacecraft_routes(client)
    api = [(m, p) for m, p in routes if p.startswith(API)]
    ui = [(m, p) for m, p in routes if not p.startswith(API)]
    assert len(api) >= 15 and ui  # the routes listed are the app's own
    for method, path in api:
        r = client.request(method, _fill(path, fleet["other"]), headers=bearer(key), json={})
        assert problem_of(r, 404)["detail"] == f"spacecraft {fleet['other']} not found", path
        # and the same answer as for a spacecraft that does not exist, to an unlimited key
        r0 = client.request(method, _fill(path, 999_999), headers=admin, json={})
        assert r0.status_code in (404, 422), (path, r0.text)
    assert login(client, key).status_code == 303  # a dashboard session of the limited key
    try:
        for method, path in ui:
            r = client.request(method, _fill(path, fleet["other"]), follow_redirects=False)
            assert r.status_code == 404, (method, path, r.status_code)
        own = client.get(_fill("/ui/spacecraft/{spacecraft_id}", fleet["own"]))
        assert own.status_code == 200
    finally:
        client.cookies.clear()
    # its own spacecraft works
    own = client.get(f"{API}/spacecraft/{fleet['own']}/bias/current", headers=bearer(key))
    assert own.status_code == 200


def test_lists_jobs_metrics_and_events_show_only_its_spacecraft(
    client: TestClient, admin: dict[str, str], fleet: dict
) -> None:
    key = _scoped(client, admin, [fleet["own_name"]], "operator")
    h = bearer(key)
    listed = client.get(API + "/spacecraft", headers=h)
    assert [s["id"] for s in listed.json()] == [fleet["own"]]
    assert listed.headers["X-Total-Count"] == "1"
    jobs = {}
    for sc in (fleet["own"], fleet["other"]):
        r = client.post(f"{API}/spacecraft/{sc}/estimations", json={}, headers=admin)
        jobs[sc] = r.json()["job_id"]
    assert [j["job_id"] for j in client.get(API + "/jobs", headers=h).json()] == [
        jobs[fleet["own"]]
    ]
    assert client.get(f"{API}/jobs/{jobs[fleet['own']]}", headers=h).status_code == 200
    problem_of(client.get(f"{API}/jobs/{jobs[fleet['other']]}", headers=h), 404)
    full = client.get("/metrics", headers=admin).text
    assert f'spacecraft_id="{fleet["other"]}"' in full  # the unlimited view has both
    mine = client.get("/metrics", headers=h).text
    assert f'spacecraft_id="{fleet["own"]}"' in mine
    assert f'spacecraft_id="{fleet["other"]}"' not in mine
    assert "magbias_jobs{" not in mine  # fleet-wide series are left out
    assert login(client, key).status_code == 303
    try:
        page = client.get("/ui/fleet")
    finally:
        client.cookies.clear()
    assert page.status_code == 200
    assert fleet["own_name"] in page.text and fleet["other_name"] not in page.text


def test_limited_key_checks_and_cli(
    client: TestClient, admin: dict[str, str], fleet: dict, settings, tmp_path: Path
) -> None:
    bad = client.post(
        API + "/keys", json={"name": "x", "role": "viewer", "spacecraft": ["NOPE"]}, headers=admin
    )
    assert problem_of(bad, 422)["errors"][0]["field"] == "body.spacecraft"
    bad = client.post(
        API + "/keys",
        json={"name": "x", "role": "admin", "spacecraft": [fleet["own_name"]]},
        headers=admin,
    )
    assert "admin" in problem_of(bad, 422)["detail"]
    env = {**os.environ, "MAGBIAS_DATABASE_URL": settings.database_url}
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "apikey",
            "create",
            "--name",
            "cli-scoped",
            "--role",
            "viewer",
            "--spacecraft",
            str(fleet["own_name"]),
        ],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
        cwd=tmp_path,
    )
    key = out.stdout.strip().splitlines()[-1]
    h = bearer(key)
    assert [s["id"] for s in client.get(API + "/spacecraft", headers=h).json()] == [fleet["own"]]
    problem_of(client.get(f"{API}/spacecraft/{fleet['other']}", headers=h), 404)
    keys = client.get(API + "/keys", headers=admin).json()
    assert {k["name"]: k["spacecraft"] for k in keys}["cli-scoped"] == [fleet["own_name"]]


def test_a_request_authenticates_in_one_query_and_sees_revocation_at_once(
    client: TestClient, app: FastAPI, admin: dict[str, str]
) -> None:
    from sqlalchemy import event

    from app.errors import UnauthorizedError
    from app.services.auth import authenticate_request, create_key, revoke_key

    a_id, a_name = _sc(client, admin)
    b_id, b_name = _sc(client, admin)
    factory = app.state.sessionmaker
    with write_session(factory) as s:
        rec, key = create_key(s, name="two-sc", role="viewer", spacecraft=[a_name, b_name])
        key_id = rec.id
    with write_session(factory) as s:
        _free, open_key = create_key(s, name="fleet", role="operator")
    statements: list[str] = []

    def seen(conn: object, cursor: object, sql: str, *args: object) -> None:
        statements.append(sql)

    engine = factory.kw["bind"]
    event.listen(engine, "before_cursor_execute", seen)
    try:
        first = authenticate_request(factory, key)  # also records the first use (an UPDATE)
        statements.clear()
        again = authenticate_request(factory, key)
        # one query (SQLite sessions also send their BEGIN)
        assert [s.split()[0] for s in statements if s.split()[0] != "BEGIN"] == ["SELECT"]
        fleet = authenticate_request(factory, open_key)
    finally:
        event.remove(engine, "before_cursor_execute", seen)
    assert first == again
    assert (again.name, again.role, again.spacecraft_ids) == (
        "two-sc",
        "viewer",
        frozenset({a_id, b_id}),
    )
    assert (fleet.role, fleet.spacecraft_ids) == ("operator", None)
    with write_session(factory) as s:
        revoke_key(s, key_id)
        s.commit()
    with pytest.raises(UnauthorizedError):
        authenticate_request(factory, key)
    with pytest.raises(UnauthorizedError):
        authenticate_request(factory, "mbk_not-a-key")
