"""The polled read endpoints (current bias, history) check their caller in the endpoint's own
thread: the same answers, in the same order, as every other viewer endpoint — the key (401),
then the request's parameters (422), the spacecraft (404); the caller is recorded for the
audit and access logs; one database connection at a time per request."""

from __future__ import annotations

import inspect
import logging

import pytest
from fastapi import APIRouter, FastAPI
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from sqlalchemy import event

from app.db.session import write_session
from tests.helpers.api import problem_of
from tests.helpers.estimates import make_result, store
from tests.helpers.factories import spacecraft_payload

API = "/api/v1"
READS = ("/bias/current", "/bias/history")


def _spacecraft_with_estimate(app: FastAPI, client: TestClient, admin: dict[str, str]) -> int:
    r = client.post(API + "/spacecraft", json=spacecraft_payload(), headers=admin)
    assert r.status_code == 201, r.text
    sc = int(r.json()["id"])
    with write_session(app.state.sessionmaker) as s:
        store(s, sc, make_result())
    return sc


@pytest.mark.parametrize("path", READS)
def test_no_key_401_before_anything_else(
    app: FastAPI, client: TestClient, admin: dict[str, str], path: str
) -> None:
    sc = _spacecraft_with_estimate(app, client, admin)
    for url in (f"{API}/spacecraft/{sc}{path}", f"{API}/spacecraft/{sc}{path}?from=bogus"):
        problem_of(client.get(url), 401)
    r = client.get(f"{API}/spacecraft/{sc}{path}", headers={"Authorization": "Bearer mbk_nope"})
    assert "unknown or revoked" in problem_of(r, 401)["detail"]


def test_bad_parameter_422_for_a_viewer(
    app: FastAPI, client: TestClient, admin: dict[str, str], viewer: dict[str, str]
) -> None:
    sc = _spacecraft_with_estimate(app, client, admin)
    for query in ("from=bogus", "after=x"):
        r = client.get(f"{API}/spacecraft/{sc}/bias/history?{query}", headers=viewer)
        problem_of(r, 422)


@pytest.mark.parametrize("path", READS)
def test_viewer_reads_and_unknown_spacecraft_404(
    app: FastAPI,
    client: TestClient,
    admin: dict[str, str],
    viewer: dict[str, str],
    path: str,
    caplog: pytest.LogCaptureFixture,
) -> None:
    sc = _spacecraft_with_estimate(app, client, admin)
    caplog.set_level(logging.INFO, logger="magbias.access")
    engine = app.state.engine
    open_now, most = [0], [0]

    def checkout(*_a: object) -> None:
        open_now[0] += 1
        most[0] = max(most[0], open_now[0])

    def checkin(*_a: object) -> None:
        open_now[0] -= 1

    event.listen(engine, "checkout", checkout)
    event.listen(engine, "checkin", checkin)
    try:
        r = client.get(f"{API}/spacecraft/{sc}{path}", headers=viewer)
    finally:
        event.remove(engine, "checkout", checkout)
        event.remove(engine, "checkin", checkin)
    assert r.status_code == 200, r.text
    assert r.headers["etag"]
    assert most[0] == 1  # the key's connection went back before the estimates' was taken
    assert open_now[0] == 0
    logged = [getattr(x, "key", None) for x in caplog.records if x.name == "magbias.access"]
    assert logged[-1] == "test-viewer"  # the caller found in the thread, in the access log
    again = client.get(
        f"{API}/spacecraft/{sc}{path}", headers={**viewer, "If-None-Match": r.headers["etag"]}
    )
    assert again.status_code == 304
    problem_of(client.get(f"{API}/spacecraft/{sc + 1000}{path}", headers=viewer), 404)


def _sync_dependencies(dependant: Dependant) -> set[str]:
    out: set[str] = set()
    for sub in dependant.dependencies:
        call = sub.call
        if call is not None and not (
            inspect.iscoroutinefunction(call)
            or inspect.isasyncgenfunction(call)
            or (not inspect.isroutine(call) and inspect.iscoroutinefunction(type(call).__call__))
        ):
            out.add(getattr(call, "__qualname__", repr(call)))
        out |= _sync_dependencies(sub)
    return out


def _routes(router: APIRouter) -> list[APIRoute]:
    out: list[APIRoute] = []
    for r in router.routes:
        if isinstance(r, APIRoute):
            out.append(r)
        elif hasattr(r, "original_router"):  # an included router
            out += _routes(r.original_router)
    return out


def test_dependencies_without_io_do_not_take_a_thread(app: FastAPI) -> None:
    """FastAPI runs a plain ``def`` dependency in the thread pool (a thread hop per request):
    only the dashboard's session lookup (a database read) is one."""
    found: set[str] = set()
    for route in _routes(app.router):
        found |= _sync_dependencies(route.dependant)
    assert found == {"_user"}
