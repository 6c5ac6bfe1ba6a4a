"""The applied vector calibration corrected = (I + D)^-1 (raw - Delta(t) - K (h - h_ref)) on
simulated truth, and what every corrected response says it applied.

Reference: the simulator's true field per sample (IGRF + external field, no bias, no scale, no
noise). A perfect calibration leaves only the 10 nT white noise of the simulation, so the rms
error per axis of the ``full`` correction must stay within 11.5 nT (the noise and at most 5.7 nT
of calibration error in quadrature); the ``bias`` correction, which leaves D B (~0.01 x 40,000
nT) and K (h - h_ref) in, must be at least 3 times worse on some axis.
"""

from __future__ import annotations

import copy
import dataclasses
import io
import json
from functools import cache
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.db.session import write_session
from app.services import series as series_svc
from calib_core import (
    EstimateResult,
    EstimationConfig,
    Simulation,
    SimulationSpec,
    applied_terms,
    calibrate,
    estimate,
    iso_to_unix,
    regressor_columns,
    simulate,
)
from tests.helpers.estimates import store
from tests.helpers.factories import spacecraft_payload, telemetry_csv
from tests.helpers.sim_cases import START, temperature_day

NOISE_NT = 10.0
FULL_RMS_MAX_NT = 11.5
D_TRUE = ((0.01, 0.002, 0.0), (0.002, -0.005, 0.001), (0.0, 0.001, 0.008))
CONFIG = {"estimation": {"regressors": ["temperature"], "attitude_ls": {"full": True}}}


@cache
def _day() -> tuple[Simulation, EstimateResult]:
    sim = simulate(
        SimulationSpec(
            start_unix=START,
            hours=24.0,
            step_s=10.0,
            noise_nT=NOISE_NT,
            temperature_amplitude_K=12.0,
            temperature_coeff_nT_per_K=(5.0, -5.0, 5.0),
            scale=D_TRUE,
            seed=11,
        )
    )
    r = estimate(sim.telemetry, [sim.tle], EstimationConfig.from_dict(CONFIG), "attitude_ls")
    return sim, r


def _rms_error(sim: Simulation, corrected: np.ndarray) -> np.ndarray:
    ok = ~np.asarray(sim.telemetry.mtq, dtype=bool)  # torquer-corrupted samples stay corrupted
    err = corrected[ok] - sim.field_true_nT[ok]
    return np.asarray(np.sqrt(np.mean(err**2, axis=0)))


def _corrected(sim: Simulation, r: EstimateResult, level: str) -> np.ndarray:
    tm = sim.telemetry
    delta = r.correction_nT(tm.time_unix, tm.mode)
    return calibrate(tm.b_nT, delta, applied_terms(r, level), regressor_columns(tm))


def test_full_correction_recovers_the_true_field() -> None:
    sim, r = _day()
    assert r.valid_axes.all() and np.all(r.scale["valid"])  # type: ignore[index]
    full = _rms_error(sim, _corrected(sim, r, "full"))
    bias = _rms_error(sim, _corrected(sim, r, "bias"))
    assert np.all(full <= FULL_RMS_MAX_NT), full
    assert np.max(bias / full) >= 3.0, (bias, full)
    assert applied_terms(r, "full").terms == ["bias", "regressors:temperature", "scale"]


def test_bias_and_regressors_remove_the_temperature_term() -> None:
    """No D: K (h - h_ref) is all that ``bias`` leaves in (5 nT/K over +-12 K: ~40 nT rms)."""
    sim = temperature_day()
    cfg = EstimationConfig.from_dict({"estimation": {"regressors": ["temperature"]}})
    r = estimate(sim.telemetry, [sim.tle], cfg, "attitude_ls")
    with_k = _rms_error(sim, _corrected(sim, r, "bias+regressors"))
    bias = _rms_error(sim, _corrected(sim, r, "bias"))
    assert np.all(with_k <= FULL_RMS_MAX_NT), with_k
    assert np.all(bias >= 3.0 * with_k), (bias, with_k)
    # full on an estimate without D: the same numbers, and it says D is not applied
    assert np.array_equal(_corrected(sim, r, "full"), _corrected(sim, r, "bias+regressors"))
    assert "scale" in applied_terms(r, "full").not_applied


def test_only_determined_terms_are_applied() -> None:
    _, r = _day()
    d = copy.deepcopy(r.to_dict())  # to_dict shares the result's dicts
    d["regressors"]["temperature"]["valid"] = [True, False, True]
    d["scale"]["valid"] = [[False] * 3] * 3
    partial = EstimateResult.from_dict(d)
    at = applied_terms(partial, "full")
    assert at.terms == ["bias", "regressors:temperature"]
    coef = d["regressors"]["temperature"]["coefficients"]
    assert at.k_nT[1, 0] == 0.0 and at.k_nT[0, 0] == coef[0]
    assert "scale" in at.not_applied and "axes y" in at.not_applied["regressors:temperature"]
    # a level that asks for nothing more applies the bias alone
    assert applied_terms(partial, "bias").terms == ["bias"]
    with pytest.raises(ValueError, match="correction"):
        applied_terms(partial, "everything")
    # the hand-written equation on five samples
    h = np.array([8.0, 14.0, 20.0, 26.0, 32.0])
    raw = np.full((5, 3), 1000.0)
    delta = np.full((5, 3), 100.0)
    k = np.array(d["regressors"]["temperature"]["coefficients"]) * [1.0, 0.0, 1.0]
    href = d["regressors"]["temperature"]["reference"]
    expect = raw - delta - (h - href)[:, None] * k[None, :]
    got = calibrate(raw, delta, at, {"temperature": h})
    assert np.allclose(got, expect, rtol=0, atol=1e-9)


def _split(sim: Simulation) -> tuple[Any, Any]:
    """The day in two passes (without attitude and ephemeris: correcting needs neither)."""
    tm = dataclasses.replace(sim.telemetry, quat_wxyz=None, r_km=None, v_km_s=None)
    half = len(tm) // 2
    first = tm.select(slice(0, half))
    second = dataclasses.replace(tm.select(slice(half, len(tm))), temperature_C=None)
    return first, second


@pytest.fixture
def corrected_scene(
    client: TestClient, app: FastAPI, admin: dict[str, str], operator: dict[str, str]
) -> dict[str, Any]:
    """A spacecraft with correction full; its day in two passes, the second without the
    temperature column; the day's attitude_ls estimate (K for temperature, D) accepted."""
    sim, r = _day()
    cfg = {"estimation": {**CONFIG["estimation"], "correction": "full"}}
    resp = client.post("/api/v1/spacecraft", json=spacecraft_payload(config=cfg), headers=admin)
    assert resp.status_code == 201, resp.text
    sc = int(resp.json()["id"])
    pass_ids = []
    for part in _split(sim):
        up = client.post(
            f"/api/v1/spacecraft/{sc}/passes",
            content=telemetry_csv(part),
            headers={**operator, "Content-Type": "text/csv"},
        )
        assert up.status_code == 201, up.text
        pass_ids.append(int(up.json()["id"]))
    with write_session(app.state.sessionmaker) as s:
        (row,) = store(s, sc, r)
    return {"sc": sc, "sim": sim, "result": r, "estimate_id": row.id, "pass_ids": pass_ids}


def test_corrected_responses_apply_and_name_the_terms(
    client: TestClient, viewer: dict[str, str], corrected_scene: dict[str, Any]
) -> None:
    sc, sim, r = corrected_scene["sc"], corrected_scene["sim"], corrected_scene["result"]
    eid, (p1, p2) = corrected_scene["estimate_id"], corrected_scene["pass_ids"]
    resp = client.get(f"/api/v1/spacecraft/{sc}/corrected?format=json", headers=viewer)
    assert resp.status_code == 200, resp.text
    assert resp.headers["X-Magbias-Correction"] == "full"
    assert resp.headers["X-Magbias-Applied-Terms"] == f"{eid}=bias,regressors:temperature,scale"
    assert (
        f"pass {p2}: estimate {eid} needs temperature"
        in resp.headers["X-Magbias-Regressors-Missing"]
    )
    doc = resp.json()
    assert doc["correction"] == "full"
    assert doc["applied_terms"][0]["terms"] == ["bias", "regressors:temperature", "scale"]
    (missing,) = doc["regressors_missing"]
    assert missing["pass_id"] == p2 and missing["columns"] == ["temperature"]
    assert missing["pass_id"] != p1
    got = np.stack([doc["bx"], doc["by"], doc["bz"]], axis=1)
    first, second = _split(sim)
    n1 = len(first)
    # the first pass: the full model recovers the true field
    head = dataclasses.replace(sim, telemetry=first, field_true_nT=sim.field_true_nT[:n1])
    assert np.all(_rms_error(head, got[:n1]) <= FULL_RMS_MAX_NT)
    # the second pass lacks the regressor: exactly raw - Delta(t), the bias only
    bias_only = second.b_nT - r.correction_nT(second.time_unix, second.mode)
    assert np.allclose(got[n1:], bias_only, rtol=0, atol=1.5e-3)
    csv = client.get(f"/api/v1/spacecraft/{sc}/corrected", headers=viewer)
    assert csv.headers["X-Magbias-Applied-Terms"] == resp.headers["X-Magbias-Applied-Terms"]
    rows = np.loadtxt(io.StringIO(csv.text), delimiter=",", skiprows=1, usecols=(1, 2, 3))
    assert np.allclose(rows, got, rtol=0, atol=1.5e-3)


def test_products_and_series_name_the_terms(
    client: TestClient, viewer: dict[str, str], corrected_scene: dict[str, Any]
) -> None:
    sc, eid = corrected_scene["sc"], corrected_scene["estimate_id"]
    pq_resp = client.get(f"/api/v1/spacecraft/{sc}/corrected?format=parquet", headers=viewer)
    assert pq_resp.status_code == 200
    meta = json.loads(pq.read_schema(io.BytesIO(pq_resp.content)).metadata[b"magbias"])
    assert meta["correction"] == "full"
    assert meta["estimates"][0]["terms"] == ["bias", "regressors:temperature", "scale"]
    assert meta["regressors_missing"][0]["estimate_id"] == eid
    series = client.get(
        f"/api/v1/spacecraft/{sc}/series?quantity=corrected&buckets=4", headers=viewer
    ).json()
    assert series["applied_terms"][0]["terms"][-1] == "scale"
    assert series["regressors_missing"][0]["columns"] == ["temperature"]


def test_history_csv_has_the_model_columns(
    client: TestClient, viewer: dict[str, str], corrected_scene: dict[str, Any]
) -> None:
    import csv

    from app.services.estimates import HISTORY_CSV_COLUMNS

    sc, r = corrected_scene["sc"], corrected_scene["result"]
    resp = client.get(f"/api/v1/spacecraft/{sc}/bias/history?format=csv", headers=viewer)
    assert resp.status_code == 200, resp.text
    reader = csv.DictReader(io.StringIO(resp.text))
    assert reader.fieldnames is not None
    assert tuple(reader.fieldnames[: len(HISTORY_CSV_COLUMNS)]) == HISTORY_CSV_COLUMNS
    (row,) = list(reader)
    k = r.regressors["temperature"]
    assert float(row["K_temperature_x"]) == k["coefficients"][0]
    assert float(row["K_temperature_sigma_z"]) == k["sigma"][2]
    assert row["K_temperature_valid_y"] == "true"
    assert float(row["K_temperature_reference"]) == k["reference"]
    assert float(row["D_xy"]) == r.scale["matrix"][0][1] and row["D_valid"] == "true"
    assert int(row["poly_degree"]) == r.poly.degree and row["poly_degree_selection"] == "fixed"
    assert row["time_shift_s"] == ""  # twostep/attitude_ls without time_shift: null


def test_dashboard_shows_the_model_terms(
    client: TestClient, keys: dict[str, str], corrected_scene: dict[str, Any]
) -> None:
    from tests.service.test_ui_pages import elements, login

    sc, r = corrected_scene["sc"], corrected_scene["result"]
    login(client, keys["viewer"])
    page = client.get(f"/ui/spacecraft/{sc}")
    assert page.status_code == 200
    html = page.text
    (section,) = elements(html, "section", id="model")
    assert f"Estimate {corrected_scene['estimate_id']} (attitude_ls)" in section["text"]
    (deg,) = elements(html, "strong", **{"data-field": "degree"})
    assert deg["text"].strip() == str(r.poly.degree)
    (row,) = elements(html, "tr", **{"data-regressor": "temperature"})
    k = r.regressors["temperature"]
    assert f"{k['coefficients'][0]:.3g} ± {k['sigma'][0]:.3g}" in row["text"]
    (scale,) = elements(html, "table", id="scale")
    assert f"{r.scale['matrix'][0][1]:.2e}" in scale["text"]
    assert "not estimated" in section["text"]  # no time shift in this estimate


def test_series_with_terms_beyond_the_bias_comes_from_the_samples(
    client: TestClient, app: FastAPI, viewer: dict[str, str], corrected_scene: dict[str, Any]
) -> None:
    """K and D vary the correction inside a summary tile, so the corrected series is computed
    from the samples: hourly buckets (aligned with the tiles) equal the same reduction of the
    corrected samples served by ``/corrected``, and the path without summaries."""
    sc = corrected_scene["sc"]
    doc = client.get(f"/api/v1/spacecraft/{sc}/corrected?format=json", headers=viewer).json()
    t = np.array([iso_to_unix(x) for x in doc["time"]])  # ISO-8601 strings
    got = np.stack([doc["bx"], doc["by"], doc["bz"]], axis=1)
    lo, hi = START, START + 24 * 3600.0
    factory = app.state.sessionmaker
    with factory() as s:
        fast = series_svc.series(s, factory, sc, "corrected", lo, hi, 24, use_summaries=True)
        exact = series_svc.series(s, factory, sc, "corrected", lo, hi, 24, use_summaries=False)
    assert fast["buckets"] == exact["buckets"]
    k = np.minimum(((t - lo) // 3600.0).astype(int), 23)
    for i, bucket in enumerate(fast["buckets"]):
        ref = got[k == i]
        assert bucket["count"] == len(ref)
        if len(ref):
            for j, axis in enumerate("xyz"):
                # the JSON answer is rounded to 1e-3 nT
                assert bucket[axis]["mean"] == pytest.approx(ref[:, j].mean(), abs=1e-3)
                assert bucket[axis]["min"] == pytest.approx(ref[:, j].min(), abs=1e-3)
