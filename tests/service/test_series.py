"""GET /series: buckets against a brute-force per-sample reference (raw, corrected and the
IGRF residual, the latter with an independent rotation through scipy), gaps as count 0 with
null statistics, and the 422 answers naming the field."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from scipy.spatial.transform import Rotation

from app.db.session import write_session
from calib_core import Telemetry, igrf_teme, iso_to_unix
from tests.helpers.api import problem_of
from tests.helpers.estimates import HOUR_S, make_result, store
from tests.helpers.factories import T0_UNIX, make_telemetry, spacecraft_payload, telemetry_csv

CSV = {"Content-Type": "text/csv"}
MOUNT = [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
FROM, TO = "2026-03-20T00:00:00.000Z", "2026-03-20T04:00:00.000Z"
BIAS = (1000.0, -800.0, 600.0)


@pytest.fixture
def scene(client: TestClient, admin: dict[str, str], operator: dict[str, str]) -> dict[str, Any]:
    """Two passes with quaternions and ephemeris columns, 1 h apart (a gap), and a constant
    estimate valid on every axis over the whole range."""
    r = client.post(
        "/api/v1/spacecraft", json=spacecraft_payload(config={"mount": MOUNT}), headers=admin
    )
    assert r.status_code == 201, r.text
    sc = int(r.json()["id"])
    tms = [
        make_telemetry(
            n=n, start_unix=T0_UNIX + t0, step_s=10.0, seed=s, quaternions=True, ephemeris=True
        )
        for n, t0, s in ((400, 0.0, 1), (500, 2 * HOUR_S, 2))
    ]
    for tm in tms:
        r = client.post(
            f"/api/v1/spacecraft/{sc}/passes", content=telemetry_csv(tm), headers=operator | CSV
        )
        assert r.status_code == 201, r.text
    app: FastAPI = client.app  # type: ignore[assignment]
    with write_session(app.state.sessionmaker) as s:
        store(s, sc, make_result(bias=BIAS, valid_from=T0_UNIX, valid_to=T0_UNIX + 5 * HOUR_S))
    return {"sc": sc, "tm": Telemetry.concatenate(tms)}


def reference(t: np.ndarray, v: np.ndarray, lo: float, hi: float, n: int) -> list[dict[str, Any]]:
    """Bucket statistics sample by sample (the last bucket closed)."""
    width = (hi - lo) / n
    members: list[list[int]] = [[] for _ in range(n)]
    for i, ti in enumerate(t):
        if lo <= ti <= hi:
            members[min(int((ti - lo) // width), n - 1)].append(i)
    out = []
    for idx in members:
        row: dict[str, Any] = {"count": len(idx)}
        for j, axis in enumerate("xyz"):
            col = [float(v[i, j]) for i in idx]
            row[axis] = (
                {"min": min(col), "max": max(col), "mean": sum(col) / len(col)} if col else None
            )
        out.append(row)
    return out


def _get(client: TestClient, h: dict[str, str], sc: int, **q: Any) -> dict[str, Any]:
    r = client.get(f"/api/v1/spacecraft/{sc}/series", params=q, headers=h)
    assert r.status_code == 200, r.text
    body: dict[str, Any] = r.json()
    return body


def _compare(got: list[dict[str, Any]], ref: list[dict[str, Any]], tol: float) -> None:
    assert [g["count"] for g in got] == [r["count"] for r in ref]
    for g, r in zip(got, ref, strict=True):
        for axis in "xyz":
            if r[axis] is None:
                assert g[axis] == {"min": None, "max": None, "mean": None, "rms": None}
                continue
            for k in ("min", "max", "mean"):
                assert g[axis][k] == pytest.approx(r[axis][k], abs=tol, rel=0), (axis, k)


@pytest.mark.parametrize("quantity", ["raw", "corrected"])
def test_buckets_match_the_per_sample_reference(
    client: TestClient, viewer: dict[str, str], scene: dict[str, Any], quantity: str
) -> None:
    tm = scene["tm"]
    body = _get(client, viewer, scene["sc"], quantity=quantity, buckets=48, **{"from": FROM}, to=TO)
    assert body["quantity"] == quantity and len(body["buckets"]) == 48
    assert body["buckets"][0]["start"] == FROM and body["buckets"][-1]["end"] == TO
    v = tm.b_nT - (np.array(BIAS) if quantity == "corrected" else 0.0)
    ref = reference(tm.time_unix, v, iso_to_unix(FROM), iso_to_unix(TO), 48)
    assert sum(r["count"] == 0 for r in ref) >= 10  # the gap and the end are gaps
    _compare(body["buckets"], ref, 1e-9)


def test_residual_to_igrf_in_the_magnetometer_frame(
    client: TestClient, viewer: dict[str, str], scene: dict[str, Any]
) -> None:
    tm = scene["tm"]
    q = tm.quat_wxyz
    body_to_eci = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    b_eci = igrf_teme(tm.r_km, tm.time_unix)
    b_body = np.einsum("nji,nj->ni", body_to_eci, b_eci)  # R^T b
    b_mag = b_body @ np.array(MOUNT)  # v_mag = mount^T v_body
    v = tm.b_nT - np.array(BIAS) - b_mag
    body = _get(
        client, viewer, scene["sc"], quantity="residual", buckets=10, **{"from": FROM}, to=TO
    )
    # 10 s sampling: the field is evaluated at every sample (no interpolation)
    _compare(
        body["buckets"], reference(tm.time_unix, v, iso_to_unix(FROM), iso_to_unix(TO), 10), 1e-6
    )


def test_default_range_is_the_data(
    client: TestClient, viewer: dict[str, str], scene: dict[str, Any]
) -> None:
    tm = scene["tm"]
    body = _get(client, viewer, scene["sc"], quantity="raw", buckets=3)
    assert iso_to_unix(body["from"]) == pytest.approx(tm.time_unix[0], abs=1e-3)
    assert iso_to_unix(body["to"]) == pytest.approx(tm.time_unix[-1], abs=1e-3)
    assert sum(b["count"] for b in body["buckets"]) == len(tm)


def test_errors_name_the_field(
    client: TestClient,
    admin: dict[str, str],
    operator: dict[str, str],
    viewer: dict[str, str],
    scene: dict[str, Any],
) -> None:
    url = f"/api/v1/spacecraft/{scene['sc']}/series"
    err = problem_of(client.get(url, params={"from": TO, "to": FROM}, headers=viewer), 422)
    assert err["errors"][0]["field"] == "query.to"
    err = problem_of(client.get(url, params={"buckets": 0}, headers=viewer), 422)
    assert "buckets" in err["errors"][0]["field"]
    err = problem_of(client.get(url, params={"quantity": "mean"}, headers=viewer), 422)
    assert "quantity" in err["errors"][0]["field"]
    # no quaternions: no residual
    r = client.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin)
    sc = r.json()["id"]
    client.post(
        f"/api/v1/spacecraft/{sc}/passes",
        content=telemetry_csv(make_telemetry(n=50)),
        headers=operator | CSV,
    )
    r = client.get(
        f"/api/v1/spacecraft/{sc}/series", params={"quantity": "residual"}, headers=viewer
    )
    err = problem_of(r, 422)
    assert err["errors"][0]["field"] == "query.quantity" and "qw..qz" in err["detail"]
    assert client.get("/api/v1/spacecraft/9999/series", headers=viewer).status_code == 404
