"""Rendered history answers are kept by entity tag: a repeated request is not rendered again,
and every change of the stored estimates (a new one, a job deleted, a spacecraft's estimates
replaced under reused ids) gives the fresh answer; the cache stays within its bytes."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import delete

from app.api.caching import RenderedCache
from app.db.jobs_models import Estimate, Job
from app.db.session import write_session
from app.services import estimates as svc
from tests.helpers.estimates import make_result, store
from tests.helpers.factories import T0_UNIX, spacecraft_payload

DAY_S = 86_400.0


def _sc(client: TestClient, admin: dict[str, str]) -> int:
    r = client.post("/api/v1/spacecraft", json=spacecraft_payload(name="SAT-C"), headers=admin)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _renders(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    json_render, csv_render = svc.history_json, svc.history_csv

    def counted_json(*a: Any, **k: Any) -> Any:
        calls.append(1)
        return json_render(*a, **k)

    def counted_csv(*a: Any, **k: Any) -> Any:
        calls.append(1)
        return csv_render(*a, **k)

    monkeypatch.setattr(svc, "history_json", counted_json)
    monkeypatch.setattr(svc, "history_csv", counted_csv)
    return calls


def test_repeated_history_is_served_from_the_cache_until_it_changes(
    client: TestClient,
    app: FastAPI,
    admin: dict[str, str],
    viewer: dict[str, str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    sc = _sc(client, admin)
    url = f"/api/v1/spacecraft/{sc}/bias/history"
    with write_session(app.state.sessionmaker) as s:
        job = Job(kind="estimation", spacecraft_id=sc, params={}, max_attempts=1)
        s.add(job)
        s.flush()
        store(s, sc, make_result(valid_to=T0_UNIX + DAY_S), job_id=job.id)
        job_id = job.id
    renders = _renders(monkeypatch)
    first = client.get(url, headers=viewer)
    assert first.status_code == 200 and first.json()[0]["job_id"] == job_id
    for params in ({}, {"format": "csv"}, {}, {"format": "csv"}):
        assert client.get(url, params=params, headers=viewer).status_code == 200
    assert len(renders) == 2  # one JSON, one CSV rendering
    assert client.get(url, headers=viewer).content == first.content
    # a new estimate
    with write_session(app.state.sessionmaker) as s:
        store(s, sc, make_result(method="twostep", valid_to=T0_UNIX + 2 * DAY_S))
    second = client.get(url, headers=viewer).json()
    assert [r["method"] for r in second] == ["orbit_geometry", "twostep"]
    # the job deleted: its estimates lose the job
    with write_session(app.state.sessionmaker) as s:
        s.execute(delete(Job).where(Job.id == job_id))
        s.commit()
    assert [r["job_id"] for r in client.get(url, headers=viewer).json()] == [None, None]
    # the estimates deleted and as many stored again under the same ids, other values
    with write_session(app.state.sessionmaker) as s:
        ids = [e.id for e in s.query(Estimate).filter(Estimate.spacecraft_id == sc)]
        s.execute(delete(Estimate).where(Estimate.spacecraft_id == sc))
        s.commit()
        rows = store(
            s,
            sc,
            make_result(bias=(1.0, 2.0, 3.0), valid_to=T0_UNIX + DAY_S),
            make_result(method="twostep", bias=(4.0, 5.0, 6.0), valid_to=T0_UNIX + 2 * DAY_S),
        )
        reused = [e.id for e in rows] == ids
    again = client.get(url, headers=viewer).json()
    assert [r["bias_nT"] for r in again] == [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], reused


def test_the_cache_keeps_within_its_bytes() -> None:
    cache = RenderedCache(max_bytes=1000)
    made: list[str] = []

    def render(tag: str, size: int) -> Any:
        def go() -> tuple[bytes, None]:
            made.append(tag)
            return b"x" * size, None

        return go

    for i in range(10):
        cache.get_or_render(f"t{i}", render(f"t{i}", 200))
    assert cache._bytes <= 1000 and len(cache._items) == 5
    cache.get_or_render("t9", render("t9", 200))  # kept: not made again
    cache.get_or_render("t0", render("t0", 200))  # evicted: made again
    assert made.count("t9") == 1 and made.count("t0") == 2
    cache.get_or_render("big", render("big", 600))  # larger than a quarter: never kept
    cache.get_or_render("big", render("big", 600))
    assert made.count("big") == 2 and cache._bytes <= 1000
