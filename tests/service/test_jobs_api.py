"""Estimation requests over HTTP (validation, defaults, configuration merge) and estimation
jobs run by an in-process worker: stored estimates with every result field, method "all",
input errors that fail without retry, job listing."""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.jobs.worker import Worker
from app.settings import Settings
from app.telemetry_io import write_pass_csv
from calib_core import Simulation, SimulationSpec, schedule_for, simulate
from tests.helpers.api import problem_of
from tests.helpers.factories import make_telemetry, spacecraft_payload, telemetry_csv
from tests.helpers.sim_cases import BIAS, START

CSV = {"Content-Type": "text/csv"}
DAY_S = 86_400.0
RESULT_FIELDS = {
    "method",
    "bias_nT",
    "sigma_nT",
    "valid_axes",
    "geometric_residual_nT",
    "per_mode",
    "epoch",
    "valid_from",
    "valid_to",
    "poly",
    "samples_used",
    "samples_rejected",
    "windows",
    "residual_rms_nT",
    "config",
}
IGRF = {"estimation": {"orbit_geometry": {"reference_mean": "igrf"}}}


@lru_cache(maxsize=1)
def short_ep() -> Simulation:
    """Eight hours of Earth pointing at 30 s (about five orbits)."""
    return simulate(
        SimulationSpec(
            start_unix=START, hours=8.0, step_s=30.0, bias_nT=BIAS, schedule=schedule_for("earth")
        )
    )


def _sc(client: TestClient, admin: dict[str, str], **kw: Any) -> int:
    r = client.post("/api/v1/spacecraft", json=spacecraft_payload(**kw), headers=admin)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _sim_sc(client: TestClient, admin: dict[str, str], operator: dict[str, str]) -> int:
    sim = short_ep()
    sc = _sc(client, admin, norad_id=sim.tle.norad_id, tle=[sim.tle.line1, sim.tle.line2])
    tm = sim.telemetry
    half = len(tm) // 2
    for part in (tm.select(slice(0, half)), tm.select(slice(half, len(tm)))):
        r = client.post(
            f"/api/v1/spacecraft/{sc}/passes",
            content=write_pass_csv(part),
            headers={**operator, **CSV},
        )
        assert r.status_code == 201, r.text
    return sc


def _run_all(app: FastAPI, settings: Settings) -> int:
    w = Worker(app.state.sessionmaker, settings.model_copy(update={"job_retry_base_s": 0.0}))
    n = 0
    while w.run_once():
        n += 1
    return n


def test_estimation_request_validation(
    client: TestClient, admin: dict[str, str], operator: dict[str, str], viewer: dict[str, str]
) -> None:
    sc = _sc(client, admin)
    url = f"/api/v1/spacecraft/{sc}/estimations"
    problem_of(client.post(url, json={}, headers=viewer), 403)
    problem_of(client.post(url, json={}), 401)
    problem_of(client.post("/api/v1/spacecraft/999/estimations", json={}, headers=operator), 404)
    bad = {"config": {"estimation": {"orbit_geometry": {"reference_mean": "model"}}}}
    body = problem_of(client.post(url, json=bad, headers=operator), 422)
    assert body["errors"][0]["field"] == "config.estimation.orbit_geometry.reference_mean"
    body = problem_of(client.post(url, json={"method": "magic"}, headers=operator), 422)
    assert "method" in body["detail"]
    body = problem_of(client.post(url, json={"from": "last tuesday"}, headers=operator), 422)
    assert body["errors"][0]["field"] == "body.from"
    body = problem_of(
        client.post(url, json={"from": "2026-03-21", "to": "2026-03-20"}, headers=operator), 422
    )
    assert body["errors"][0]["field"] == "body.from"
    problem_of(client.post(url, json={"unknown": 1}, headers=operator), 422)
    problem_of(client.get("/api/v1/jobs/424242", headers=viewer), 404)


def test_defaults_and_configuration_merge(
    client: TestClient, admin: dict[str, str], operator: dict[str, str], viewer: dict[str, str]
) -> None:
    sc = _sc(client, admin)
    tm = make_telemetry(n=100)
    r = client.post(
        f"/api/v1/spacecraft/{sc}/passes", content=telemetry_csv(tm), headers={**operator, **CSV}
    )
    assert r.status_code == 201
    url = f"/api/v1/spacecraft/{sc}/estimations"
    r = client.post(url, json={}, headers=operator)
    assert r.status_code == 202 and r.headers["Location"] == f"/api/v1/jobs/{r.json()['job_id']}"
    job = client.get(f"/api/v1/jobs/{r.json()['job_id']}", headers=viewer).json()
    assert (job["status"], job["attempts"], job["trigger"]) == ("queued", 0, "api")
    end = float(tm.time_unix[-1])
    assert job["params"]["to_unix"] == end  # the newest data
    assert job["params"]["from_unix"] == end - 3 * DAY_S  # default lookback_days 3
    assert job["params"]["method"] is None

    patch = {"estimation": {"lookback_days": 0.5, "orbit_geometry": {"poly_degree": 1}}}
    r = client.post(
        url, json={"method": "twostep", "to": end - 10, "config": patch}, headers=operator
    )
    job = client.get(f"/api/v1/jobs/{r.json()['job_id']}", headers=viewer).json()
    assert job["params"]["method"] == "twostep"
    assert job["params"]["from_unix"] == end - 10 - 0.5 * DAY_S
    og = job["config"]["estimation"]["orbit_geometry"]
    assert og["poly_degree"] == 1 and og["reference_mean"] == "zero"  # merged over the stored
    stored = client.get(f"/api/v1/spacecraft/{sc}", headers=viewer).json()["config"]
    assert stored["estimation"]["orbit_geometry"]["poly_degree"] is None  # unchanged

    listed = client.get("/api/v1/jobs", params={"spacecraft_id": sc}, headers=viewer)
    assert listed.headers["X-Total-Count"] == "2"
    assert [j["params"]["method"] for j in listed.json()] == ["twostep", None]


def test_estimation_job_stores_the_estimate(
    client: TestClient,
    app: FastAPI,
    settings: Settings,
    admin: dict[str, str],
    operator: dict[str, str],
    viewer: dict[str, str],
) -> None:
    sc = _sim_sc(client, admin, operator)
    r = client.post(
        f"/api/v1/spacecraft/{sc}/estimations",
        json={"method": "orbit_geometry", "config": IGRF},
        headers=operator,
    )
    jid = r.json()["job_id"]
    assert _run_all(app, settings) == 1
    job = client.get(f"/api/v1/jobs/{jid}", headers=viewer).json()
    assert job["status"] == "succeeded" and job["attempts"] == 1, job
    assert job["duration_s"] > 0 and job["finished_at"] >= job["started_at"]
    res = job["result"]
    assert set(res) >= RESULT_FIELDS
    assert res["valid_axes"] == [True, True, True]
    # eight hours with the IGRF mean: every axis near the truth (3 sigma + 30 nT floor)
    err = np.asarray(res["bias_nT"]) - np.asarray(BIAS)
    assert np.all(np.abs(err) <= 3 * np.asarray(res["sigma_nT"]) + 30.0), err
    hist = client.get(f"/api/v1/spacecraft/{sc}/bias/history", headers=viewer).json()
    assert [(h["id"], h["job_id"]) for h in hist] == [(res["estimate_id"], jid)]
    assert hist[0]["bias_nT"] == res["bias_nT"] and hist[0]["epoch"] == res["epoch"]
    cur = client.get(f"/api/v1/spacecraft/{sc}/bias/current", headers=viewer).json()
    assert cur["estimate_id"] == res["estimate_id"] and cur["bias_nT"] == res["bias_nT"]


def test_method_all_stores_each_method(
    client: TestClient,
    app: FastAPI,
    settings: Settings,
    admin: dict[str, str],
    operator: dict[str, str],
    viewer: dict[str, str],
) -> None:
    sc = _sim_sc(client, admin, operator)
    r = client.post(
        f"/api/v1/spacecraft/{sc}/estimations",
        json={"method": "all", "config": IGRF},
        headers=operator,
    )
    jid = r.json()["job_id"]
    _run_all(app, settings)
    job = client.get(f"/api/v1/jobs/{jid}", headers=viewer).json()
    assert job["status"] == "succeeded", job
    res = job["result"]
    assert res["method"] == "all" and set(res["estimate_ids"]) == set(res["results"])
    assert "orbit_geometry" in res["results"] and isinstance(res["comparison"], list)
    hist = client.get(f"/api/v1/spacecraft/{sc}/bias/history", headers=viewer).json()
    assert sorted((h["method"], h["id"]) for h in hist) == sorted(
        (m, i) for m, i in res["estimate_ids"].items()
    )
    assert {h["job_id"] for h in hist} == {jid}
    for m, i in res["estimate_ids"].items():
        row = next(h for h in hist if h["id"] == i)
        assert row["bias_nT"] == res["results"][m]["bias_nT"]
        assert not row["alert"]  # estimates of one job are not compared with each other


def test_input_errors_fail_without_retry(
    client: TestClient,
    app: FastAPI,
    settings: Settings,
    admin: dict[str, str],
    operator: dict[str, str],
    viewer: dict[str, str],
) -> None:
    sc = _sc(client, admin)
    tm = make_telemetry(n=400)  # no quaternions
    client.post(
        f"/api/v1/spacecraft/{sc}/passes", content=telemetry_csv(tm), headers={**operator, **CSV}
    )
    url = f"/api/v1/spacecraft/{sc}/estimations"
    empty = client.post(url, json={"from": "2030-01-01", "to": "2030-01-02"}, headers=operator)
    noq = client.post(url, json={"method": "attitude_ls"}, headers=operator)
    _run_all(app, settings)
    j1 = client.get(f"/api/v1/jobs/{empty.json()['job_id']}", headers=viewer).json()
    j2 = client.get(f"/api/v1/jobs/{noq.json()['job_id']}", headers=viewer).json()
    for j in (j1, j2):
        assert (j["status"], j["state"], j["dead"], j["attempts"]) == ("failed", "failed", False, 1)
        assert "result" not in j
    assert j1["error"].startswith(f"no samples of spacecraft {sc} between 2030-01-01")
    assert "quaternions" in j2["error"]
    failed = client.get("/api/v1/jobs", params={"status": "failed"}, headers=viewer).json()
    assert {j["job_id"] for j in failed} == {j1["job_id"], j2["job_id"]}
