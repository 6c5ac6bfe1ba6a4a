"""POST/GET /spacecraft/{id}/ephemerides (CCSDS OEM, KVN and XML), and estimation jobs that
use a stored OEM in preference to the TLE, saying so in ``ephemeris_sources``."""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.jobs.worker import Worker
from app.settings import Settings
from app.telemetry_io import write_pass_csv
from calib_core import (
    Simulation,
    SimulationSpec,
    oem_from_teme,
    propagate,
    schedule_for,
    simulate,
    unix_to_iso,
    write_oem_kvn,
)
from tests.helpers.api import problem_of
from tests.helpers.factories import spacecraft_payload
from tests.helpers.sim_cases import BIAS, START

KVN = {"Content-Type": "text/plain"}
CSV = {"Content-Type": "text/csv"}


@lru_cache(maxsize=1)
def _sim() -> Simulation:
    return simulate(
        SimulationSpec(
            start_unix=START, hours=8.0, step_s=30.0, bias_nT=BIAS, schedule=schedule_for("earth")
        )
    )


def _oem_text(t0: float, t1: float, frame: str = "EME2000") -> str:
    sim = _sim()
    t = np.arange(t0, t1 + 1.0, 60.0)
    r, v, _ = propagate([sim.tle], t)
    return write_oem_kvn(
        oem_from_teme(t, r, v, object_name="SIM", object_id="2026-001A", ref_frame=frame)
    )


def _spacecraft(client: TestClient, admin: dict[str, str]) -> int:
    tle = _sim().tle
    body = spacecraft_payload(norad_id=tle.norad_id, tle=[tle.line1, tle.line2])
    r = client.post("/api/v1/spacecraft", json=body, headers=admin)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def test_post_and_list(
    client: TestClient, admin: dict[str, str], operator: dict[str, str], viewer: dict[str, str]
) -> None:
    sc = _spacecraft(client, admin)
    url = f"/api/v1/spacecraft/{sc}/ephemerides"
    text = _oem_text(START, START + 3600.0)
    r = client.post(url, content=text, headers={**operator, **KVN})
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["start"] == unix_to_iso(START) and out["end"] == unix_to_iso(START + 3600.0)
    assert (out["frame"], out["states"], out["source"]) == ("EME2000", 61, f"oem:{out['id']}")
    listed = client.get(url, headers=viewer)
    assert listed.headers["X-Total-Count"] == "1"
    assert [e["id"] for e in listed.json()] == [out["id"]]
    problem_of(client.post(url, content=text, headers={**viewer, **KVN}), 403)
    problem_of(client.post(url, content=text, headers=operator | CSV), 415)
    problem_of(
        client.post(
            "/api/v1/spacecraft/999/ephemerides", content=text, headers={**operator, **KVN}
        ),
        404,
    )


def test_malformed_oem_is_422_naming_line_and_keyword(
    client: TestClient, admin: dict[str, str], operator: dict[str, str]
) -> None:
    sc = _spacecraft(client, admin)
    url = f"/api/v1/spacecraft/{sc}/ephemerides"
    text = _oem_text(START, START + 600.0)
    lines = text.splitlines()
    frame_line = lines.index("REF_FRAME = EME2000") + 1
    bad = text.replace("REF_FRAME = EME2000", "REF_FRAME = ICRF")
    body = problem_of(client.post(url, content=bad, headers={**operator, **KVN}), 422)
    err = body["errors"][0]
    assert (err["line"], err["keyword"]) == (frame_line, "REF_FRAME")
    assert err["field"] == f"body line {frame_line} (REF_FRAME)"
    assert "ICRF" in body["detail"]
    data_line = lines.index("META_STOP") + 3
    lines[data_line - 1] = lines[data_line - 1].rsplit(" ", 1)[0] + " abc"
    body = problem_of(client.post(url, content="\n".join(lines), headers={**operator, **KVN}), 422)
    assert (body["errors"][0]["line"], body["errors"][0]["keyword"]) == (data_line, "Z_DOT")
    body = problem_of(
        client.post(
            url,
            content="<oem><body/></oem>",
            headers={**operator, "Content-Type": "application/xml"},
        ),
        422,
    )
    assert body["errors"][0]["field"] == "body.segment"
    assert client.get(url, headers=operator).headers["X-Total-Count"] == "0"


def _run_all(app: FastAPI, settings: Settings) -> None:
    w = Worker(app.state.sessionmaker, settings.model_copy(update={"job_retry_base_s": 0.0}))
    while w.run_once():
        pass


def _estimate(
    client: TestClient, app: FastAPI, settings: Settings, sc: int, operator: dict[str, str]
) -> dict:
    r = client.post(
        f"/api/v1/spacecraft/{sc}/estimations", json={"method": "twostep"}, headers=operator
    )
    assert r.status_code == 202, r.text
    _run_all(app, settings)
    job = client.get(f"/api/v1/jobs/{r.json()['job_id']}", headers=operator).json()
    assert job["status"] == "succeeded", job
    return dict(job["result"])


def test_estimation_prefers_the_oem_and_reports_sources(
    client: TestClient,
    app: FastAPI,
    settings: Settings,
    admin: dict[str, str],
    operator: dict[str, str],
) -> None:
    """Passes without x..vz: the TLE serves them all; after an OEM covering the first half
    (ITRF) is posted, it serves that half and the TLE the rest, with the same bias."""
    sim = _sim()
    sc = _spacecraft(client, admin)
    tm = dataclasses.replace(sim.telemetry, r_km=None, v_km_s=None)
    r = client.post(
        f"/api/v1/spacecraft/{sc}/passes", content=write_pass_csv(tm), headers={**operator, **CSV}
    )
    assert r.status_code == 201, r.text
    tle_id = client.get(f"/api/v1/spacecraft/{sc}/tles", headers=operator).json()[0]["id"]
    before = _estimate(client, app, settings, sc, operator)
    assert [s["source"] for s in before["ephemeris_sources"]] == [f"tle:{tle_id}"]
    mid = float(tm.time_unix[len(tm) // 2])
    r = client.post(
        f"/api/v1/spacecraft/{sc}/ephemerides",
        content=_oem_text(START - 600.0, mid, frame="ITRF"),
        headers={**operator, **KVN},
    )
    oem_id = r.json()["id"]
    after = _estimate(client, app, settings, sc, operator)
    sources = after["ephemeris_sources"]
    assert [s["source"] for s in sources] == [f"oem:{oem_id}", f"tle:{tle_id}"]
    assert sources[0]["from"] == unix_to_iso(float(tm.time_unix[0]))
    assert sources[1]["to"] == unix_to_iso(float(tm.time_unix[-1]))
    diff = np.abs(np.asarray(after["bias_nT"]) - np.asarray(before["bias_nT"]))
    assert (diff < 0.01 * np.asarray(before["sigma_nT"])).all(), diff
