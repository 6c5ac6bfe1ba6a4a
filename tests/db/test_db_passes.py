"""Stored samples on the real databases: bit-for-bit round trip upload → database →
load_samples, trimming across passes, and concurrent uploads against a real server process."""

from __future__ import annotations

import threading
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.errors import NotFoundError
from app.services import passes as svc
from app.telemetry_io import parse_pass
from calib_core import Telemetry
from tests.helpers.api import bearer
from tests.helpers.factories import (
    T0_UNIX,
    make_telemetry,
    spacecraft_payload,
    telemetry_csv,
    telemetry_json,
)
from tests.helpers.servers import LiveServer

CSV = {"Content-Type": "text/csv"}


def _make_sc(client: TestClient, admin: dict[str, str]) -> int:
    r = client.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin)
    assert r.status_code == 201
    return int(r.json()["id"])


def test_round_trip_bit_for_bit(client: TestClient, app, admin, operator) -> None:
    sc = _make_sc(client, admin)
    # arbitrary (not decimal) floats and every optional column
    tm = make_telemetry(
        n=500,
        quaternions=True,
        ephemeris=True,
        temperature=True,
        decimals=None,
        seed=7,
        modes=("earth", "sun", "safe"),
    )
    body = telemetry_csv(tm)
    validated = parse_pass(body, "text/csv")  # the reference: what validation yields
    r = client.post(f"/api/v1/spacecraft/{sc}/passes", content=body, headers={**operator, **CSV})
    assert r.status_code == 201, r.text
    with app.state.sessionmaker() as s:
        loaded = svc.load_samples(s, sc, None, None)
        one = svc.load_pass(s, sc, r.json()["id"])
    assert loaded.equals(validated) and one.equals(validated)
    # columns that validation leaves alone equal the factory's values bit for bit
    assert loaded.time_unix.tobytes() == tm.time_unix.tobytes()
    assert loaded.b_nT.tobytes() == tm.b_nT.tobytes()
    assert loaded.r_km is not None and loaded.r_km.tobytes() == tm.r_km.tobytes()  # type: ignore[union-attr]
    assert list(loaded.mode) == list(tm.mode)
    assert loaded.mtq is not None and np.array_equal(loaded.mtq, tm.mtq)  # type: ignore[arg-type]
    # quaternions are normalised by validation: within 1 ulp-ish of the (unit) input
    assert loaded.quat_wxyz is not None
    assert np.max(np.abs(loaded.quat_wxyz - tm.quat_wxyz)) < 1e-15  # type: ignore[operator]


def test_load_samples_concatenates_and_trims(client: TestClient, app, admin, operator) -> None:
    sc = _make_sc(client, admin)
    parts = [make_telemetry(n=50, start_unix=T0_UNIX + 1000.0 * k, seed=k) for k in range(3)]
    for k, tm in enumerate(parts):
        body = telemetry_json(tm, time_format="unix") if k == 1 else telemetry_csv(tm)
        ctype = "application/json" if k == 1 else "text/csv"
        r = client.post(
            f"/api/v1/spacecraft/{sc}/passes",
            content=body,
            headers={**operator, "Content-Type": ctype},
        )
        assert r.status_code == 201, r.text
    every = Telemetry.concatenate(parts)
    lo, hi = T0_UNIX + 250.0, T0_UNIX + 2100.0  # inside pass 0 .. inside pass 2, closed
    want = every.select((every.time_unix >= lo) & (every.time_unix <= hi))
    with app.state.sessionmaker() as s:
        got = svc.load_samples(s, sc, lo, hi)
        assert got.equals(want)
        assert got.time_unix[0] == lo and got.time_unix[-1] == hi
        assert svc.load_samples(s, sc, None, None).equals(every)
        empty = svc.load_samples(s, sc, T0_UNIX + 600.0, T0_UNIX + 900.0)  # a gap
        assert len(empty) == 0 and empty.b_nT.shape == (0, 3)
        with pytest.raises(NotFoundError):
            svc.load_samples(s, sc + 100, None, None)


def _upload_all(server: LiveServer, url: str, bodies: list[bytes]) -> list[httpx.Response]:
    barrier = threading.Barrier(len(bodies))
    out: list[Any] = [None] * len(bodies)

    def run(i: int) -> None:
        with httpx.Client(timeout=60) as c:
            barrier.wait()
            try:
                out[i] = c.post(url, content=bodies[i], headers={**server.headers(), **CSV})
            except httpx.HTTPError as exc:  # recorded, fails the test below
                out[i] = exc

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(bodies))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(isinstance(r, httpx.Response) for r in out), out
    return out


@pytest.mark.e2e
def test_20_concurrent_identical_uploads_store_one_pass(server: LiveServer, tmp_path: Path) -> None:
    hdr = server.headers()
    r = httpx.post(f"{server.base_url}/api/v1/spacecraft", json=spacecraft_payload(), headers=hdr)
    assert r.status_code == 201, r.text
    url = f"{server.base_url}/api/v1/spacecraft/{r.json()['id']}/passes"
    body = telemetry_csv(make_telemetry(n=2000))
    answers = _upload_all(server, url, [body] * 20)
    codes = Counter(a.status_code for a in answers)
    assert codes == {201: 1, 200: 19}, [a.text for a in answers if a.status_code >= 300]
    assert len({a.json()["id"] for a in answers}) == 1
    listing = httpx.get(url, headers=hdr)
    assert listing.headers["X-Total-Count"] == "1"


@pytest.mark.e2e
def test_concurrent_overlapping_uploads_store_one(server: LiveServer) -> None:
    hdr = server.headers()
    r = httpx.post(f"{server.base_url}/api/v1/spacecraft", json=spacecraft_payload(), headers=hdr)
    url = f"{server.base_url}/api/v1/spacecraft/{r.json()['id']}/passes"
    bodies = [telemetry_csv(make_telemetry(n=500, seed=i)) for i in range(8)]  # same times
    answers = _upload_all(server, url, bodies)
    codes = Counter(a.status_code for a in answers)
    assert codes == {201: 1, 409: 7}, [a.text for a in answers]
    stored = next(a.json()["id"] for a in answers if a.status_code == 201)
    assert all(a.json()["stored_pass_id"] == stored for a in answers if a.status_code == 409)


@pytest.mark.e2e
def test_serve_prints_bootstrap_key_and_413_over_http(db_url: str, tmp_path: Path) -> None:
    from tests.helpers.servers import live_server

    with live_server(db_url, tmp_path, MAGBIAS_MAX_UPLOAD_BYTES="4000") as srv:
        out = srv.stdout_path.read_text()
        assert f"MAGBIAS ADMIN KEY: {srv.admin_key}" in out
        hdr = bearer(srv.admin_key)
        r = httpx.post(f"{srv.base_url}/api/v1/spacecraft", json=spacecraft_payload(), headers=hdr)
        url = f"{srv.base_url}/api/v1/spacecraft/{r.json()['id']}/passes"
        big = telemetry_csv(make_telemetry(n=300))
        assert len(big) > 4000
        resp = httpx.post(url, content=big, headers={**hdr, **CSV})
        assert resp.status_code == 413 and resp.headers["content-type"].startswith(
            "application/problem+json"
        )
        assert httpx.get(url, headers=hdr).json() == []
        assert "request_id" in srv.stderr_path.read_text()  # structured request log on stderr
