"""HAPI 3.1 at /hapi: the endpoints and their errors (HAPI status codes with their HTTP
statuses), the three formats and parameter subsets against /corrected and the uploaded raw
field, Delta(t) and its validity flags, keys in the header and in the path (never in a log),
keys limited to spacecraft; and the real ``hapiclient`` against a running server."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import create_engine
from sqlalchemy.orm import sessionmaker

from app.api.middleware import RedactKeyFilter
from app.db.session import write_session
from calib_core import Telemetry, iso_to_unix
from tests.helpers.api import bearer
from tests.helpers.estimates import HOUR_S, make_result, store
from tests.helpers.factories import T0_UNIX, make_telemetry, spacecraft_payload, telemetry_csv
from tests.helpers.servers import live_server

CSV = {"Content-Type": "text/csv"}
START = "2026-03-20T00:00:00.000Z"
STOP = "2026-03-20T04:00:00.000Z"  # after the last sample (03:06:20)
#: /corrected writes 3 decimals: half a unit of the last digit, plus float slack
CSV_ROUNDING_NT = 0.0005 + 1e-9


def _setup(client: TestClient, admin: dict[str, str], operator: dict[str, str]) -> dict[str, Any]:
    """A spacecraft with two passes (the second with a gap before it) and an estimate valid on
    x and y from 01:00, with a drift, so Delta(t) varies and z stays uncorrected."""
    body = spacecraft_payload()
    r = client.post("/api/v1/spacecraft", json=body, headers=admin)
    assert r.status_code == 201, r.text
    sc = int(r.json()["id"])
    tms = [
        make_telemetry(n=300, start_unix=T0_UNIX, step_s=20.0, seed=1),
        make_telemetry(n=200, start_unix=T0_UNIX + 2 * HOUR_S, step_s=20.0, seed=2),
    ]
    for tm in tms:
        r = client.post(
            f"/api/v1/spacecraft/{sc}/passes", content=telemetry_csv(tm), headers=operator | CSV
        )
        assert r.status_code == 201, r.text
    app: FastAPI = client.app  # type: ignore[assignment]
    with write_session(app.state.sessionmaker) as s:
        store(
            s,
            sc,
            make_result(
                valid=(True, True, False),
                valid_from=T0_UNIX + HOUR_S,
                valid_to=T0_UNIX + 2.5 * HOUR_S,
                drift_nT_per_h=(3.0, -2.0, 1.0),
            ),
        )
    return {"sc": sc, "name": body["name"], "tm": Telemetry.concatenate(tms)}


@pytest.fixture
def scene(client: TestClient, admin: dict[str, str], operator: dict[str, str]) -> dict[str, Any]:
    return _setup(client, admin, operator)


def _corrected(client: TestClient, h: dict[str, str], sc: int) -> tuple[np.ndarray, np.ndarray]:
    r = client.get(f"/api/v1/spacecraft/{sc}/corrected?from={START}&to={STOP}", headers=h)
    assert r.status_code == 200, r.text
    lines = r.text.strip().splitlines()[1:]
    t = np.array([iso_to_unix(ln.split(",")[0]) for ln in lines])
    b = np.array([[float(x) for x in ln.split(",")[1:]] for ln in lines])
    return t, b


def _hapi_error(r: httpx.Response, http_status: int, code: int) -> str:
    assert r.status_code == http_status, r.text
    body = r.json()
    assert body["HAPI"] == "3.1" and body["status"]["code"] == code, body
    return str(body["status"]["message"])


def _parse_csv(text: str, width: int) -> tuple[np.ndarray, np.ndarray]:
    rows = [ln.split(",") for ln in text.strip().splitlines() if not ln.startswith("#")]
    assert all(len(r) == 1 + width for r in rows)
    return np.array([iso_to_unix(r[0]) for r in rows]), np.array(
        [[float(x) for x in r[1:]] for r in rows]
    )


def test_capabilities_about_catalog_info(
    client: TestClient, viewer: dict[str, str], scene: dict[str, Any]
) -> None:
    caps = client.get("/hapi/capabilities").json()
    assert caps["HAPI"] == "3.1" and caps["status"] == {"code": 1200, "message": "OK"}
    assert sorted(caps["outputFormats"]) == ["binary", "csv", "json"]
    assert client.get("/hapi/about").json()["id"] == "magbias"
    _hapi_error(client.get("/hapi/catalog"), 401, 1400)
    cat = client.get("/hapi/catalog", headers=viewer).json()["catalog"]
    name = scene["name"]
    assert [c["id"] for c in cat] == [f"{name}/mag_raw", f"{name}/mag_corrected", f"{name}/bias"]
    info = client.get(f"/hapi/info?dataset={name}/bias", headers=viewer).json()
    assert [p["name"] for p in info["parameters"]] == ["Time", "bias", "bias_valid"]
    assert info["parameters"][0] == {**info["parameters"][0], "type": "isotime", "length": 24}
    tm = scene["tm"]
    assert iso_to_unix(info["startDate"]) == pytest.approx(tm.time_unix[0], abs=1e-3)
    assert iso_to_unix(info["stopDate"]) == pytest.approx(tm.time_unix[-1], abs=1e-3)
    sub = client.get(f"/hapi/info?id={name}/bias&parameters=bias_valid", headers=viewer).json()
    assert [p["name"] for p in sub["parameters"]] == ["Time", "bias_valid"]


def test_three_formats_agree_with_corrected(
    client: TestClient, viewer: dict[str, str], scene: dict[str, Any]
) -> None:
    name, sc = scene["name"], scene["sc"]
    t_ref, b_ref = _corrected(client, viewer, sc)
    q = f"/hapi/data?dataset={name}/mag_corrected&start={START}&stop={STOP}"
    r = client.get(q, headers=viewer)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    t, b = _parse_csv(r.text, 3)
    assert np.allclose(t, t_ref, atol=1e-3, rtol=0) and t.shape[0] == 500
    assert np.max(np.abs(b - b_ref)) <= CSV_ROUNDING_NT
    binary = client.get(q + "&format=binary", headers=viewer).content
    rec = np.frombuffer(binary, dtype=[("Time", "S24"), ("B_corrected", "<f8", (3,))])
    assert np.array_equal(rec["B_corrected"], b)  # the CSV numbers are the shortest round trip
    assert [x.decode() for x in rec["Time"][:2]] == [START, "2026-03-20T00:00:20.000Z"]
    doc = client.get(q + "&format=json", headers=viewer).json()
    assert doc["format"] == "json" and doc["status"]["code"] == 1200
    assert [p["name"] for p in doc["parameters"]] == ["Time", "B_corrected"]
    assert np.array_equal(np.array([row[1] for row in doc["data"]]), b)
    raw = client.get(q.replace("mag_corrected", "mag_raw") + "&format=binary", headers=viewer)
    rec = np.frombuffer(raw.content, dtype=[("Time", "S24"), ("B_raw", "<f8", (3,))])
    assert np.array_equal(rec["B_raw"], scene["tm"].b_nT)


def test_bias_and_validity_flags(
    client: TestClient, viewer: dict[str, str], scene: dict[str, Any]
) -> None:
    name, tm = scene["name"], scene["tm"]
    q = f"/hapi/data?dataset={name}/bias&start={START}&stop={STOP}&format=binary"
    dt = [("Time", "S24"), ("bias", "<f8", (3,)), ("bias_valid", "<i4", (3,))]
    rec = np.frombuffer(client.get(q, headers=viewer).content, dtype=dt)
    t = tm.time_unix
    # reference: Delta(t) = b + slope (t - valid_to) on x, y from valid_from on (rule 1 inside,
    # rule 2 after valid_to: the constant bias), nothing before valid_from nor ever on z
    vf, vt = T0_UNIX + HOUR_S, T0_UNIX + 2.5 * HOUR_S
    on = t >= vf
    slope = np.array([3.0, -2.0]) / HOUR_S
    expect = np.zeros((t.shape[0], 3))
    dt_s = np.minimum(t, vt) - vt
    expect[:, :2] = (np.array([1000.0, -800.0])[None, :] + slope[None, :] * dt_s[:, None]) * on[
        :, None
    ]
    assert np.array_equal(rec["bias_valid"], np.stack([on, on, np.zeros_like(on)], 1))
    assert np.allclose(rec["bias"], expect, atol=1e-9, rtol=0)
    # parameters= subset and include=header
    r = client.get(
        q.replace("binary", "csv") + "&parameters=bias_valid&include=header", headers=viewer
    )
    head = "\n".join(ln[1:] for ln in r.text.splitlines() if ln.startswith("#"))
    assert [p["name"] for p in json.loads(head)["parameters"]] == ["Time", "bias_valid"]
    _, flags = _parse_csv(r.text, 3)
    assert np.array_equal(flags, rec["bias_valid"])


def test_stop_is_exclusive_and_key_in_path(
    client: TestClient, keys: dict[str, str], scene: dict[str, Any]
) -> None:
    name = scene["name"]
    stop = "2026-03-20T00:01:00.000Z"  # the samples at 0, 20, 40 s; not the one at 60 s
    r = client.get(
        f"/hapi/key/{keys['viewer']}/data?dataset={name}/mag_raw&start={START}&stop={stop}"
    )
    t, _ = _parse_csv(r.text, 3)
    assert np.allclose(t - T0_UNIX, [0.0, 20.0, 40.0])
    _hapi_error(client.get("/hapi/key/nope/catalog"), 401, 1400)
    assert client.get(f"/hapi/key/{keys['viewer']}/capabilities").status_code == 200


@pytest.mark.parametrize(
    ("query", "http_status", "code"),
    [
        ("dataset={n}/mag_raw&start={a}&stop={b}&color=red", 400, 1401),
        ("dataset={n}/mag_raw&start=yesterday&stop={b}", 400, 1402),
        ("dataset={n}/mag_raw&start={a}&stop=2026-13-01T00:00Z", 400, 1403),
        ("dataset={n}/mag_raw&start={b}&stop={a}", 400, 1404),
        ("dataset={n}/mag_raw&start=2027-01-01Z&stop=2027-01-02Z", 400, 1405),
        ("dataset={n}/nope&start={a}&stop={b}", 404, 1406),
        ("dataset=NOSUCH/mag_raw&start={a}&stop={b}", 404, 1406),
        ("dataset={n}/mag_raw&start={a}&stop={b}&parameters=Bx", 404, 1407),
        ("dataset={n}/mag_raw&start={a}&stop={b}&format=xml", 400, 1409),
        ("dataset={n}/mag_raw&start={a}&stop={b}&include=all", 400, 1410),
        ("dataset={n}/bias&start={a}&stop={b}&parameters=bias_valid,bias", 400, 1411),
        ("start={a}&stop={b}", 400, 1400),
        ("dataset={n}/mag_raw&start={a}", 400, 1403),
    ],
)
def test_data_errors(
    client: TestClient,
    viewer: dict[str, str],
    scene: dict[str, Any],
    query: str,
    http_status: int,
    code: int,
) -> None:
    q = query.format(n=scene["name"], a=START, b=STOP)
    _hapi_error(client.get(f"/hapi/data?{q}", headers=viewer), http_status, code)


def test_day_of_year_times_and_no_data(
    client: TestClient, viewer: dict[str, str], scene: dict[str, Any]
) -> None:
    name = scene["name"]
    # 2026-079 is 2026-03-20; 01:40-02:00 lies in the gap between the passes
    r = client.get(
        f"/hapi/data?dataset={name}/mag_raw&start=2026-079T01:40Z&stop=2026-079T02:00Z&format=json",
        headers=viewer,
    )
    assert r.status_code == 200 and r.json()["status"]["code"] == 1201 and r.json()["data"] == []


def test_limited_key_sees_only_its_spacecraft(
    client: TestClient, admin: dict[str, str], operator: dict[str, str], scene: dict[str, Any]
) -> None:
    other = _setup(client, admin, operator)
    r = client.post(
        "/api/v1/keys",
        json={"name": "one-sc", "role": "viewer", "spacecraft": [other["name"]]},
        headers=admin,
    )
    assert r.status_code == 201, r.text
    h = bearer(r.json()["key"])
    ids = [c["id"] for c in client.get("/hapi/catalog", headers=h).json()["catalog"]]
    assert ids and all(i.startswith(other["name"] + "/") for i in ids)
    q = f"/hapi/info?dataset={scene['name']}/mag_raw"
    _hapi_error(client.get(q, headers=h), 404, 1406)


def test_keys_are_redacted_from_the_access_logs(caplog: pytest.LogCaptureFixture) -> None:
    record = logging.LogRecord(
        "uvicorn.access",
        logging.INFO,
        __file__,
        1,
        '%s - "%s %s HTTP/%s" %d',
        ("127.0.0.1:5000", "GET", "/hapi/key/mbk_SECRET/data?dataset=a/mag_raw", "1.1", 200),
        None,
    )
    assert RedactKeyFilter().filter(record)
    assert record.getMessage() == (
        '127.0.0.1:5000 - "GET /hapi/key/***/data?dataset=a/mag_raw HTTP/1.1" 200'
    )


# -- the real hapiclient against a running server ----------------------------------------


@pytest.mark.e2e
def test_hapiclient_against_a_running_server(tmp_path: Path) -> None:
    hapiclient = pytest.importorskip("hapiclient")
    url = f"sqlite:///{tmp_path / 'hapi.db'}"
    with live_server(url, tmp_path) as srv:
        api = srv.base_url + "/api/v1"
        with httpx.Client(headers=srv.headers(), timeout=30) as http:
            body = spacecraft_payload()
            sc = http.post(api + "/spacecraft", json=body).json()["id"]
            tm = make_telemetry(n=2000, step_s=5.0, seed=4)
            r = http.post(f"{api}/spacecraft/{sc}/passes", content=telemetry_csv(tm), headers=CSV)
            assert r.status_code == 201, r.text
            engine = create_engine(url)
            with write_session(sessionmaker(engine)) as s:
                store(s, sc, make_result(drift_nT_per_h=(2.0, 1.0, -1.0)))
            engine.dispose()
            ref = http.get(f"{api}/spacecraft/{sc}/corrected?from={START}&to={STOP}").text
            key = http.post(api + "/keys", json={"name": "hapi", "role": "viewer"}).json()["key"]
        server = f"{srv.base_url}/hapi/key/{key}"
        opts = {"logging": False, "usecache": False, "cachedir": str(tmp_path / "hapi-cache")}
        ds = f"{body['name']}/mag_corrected"
        cat = hapiclient.hapi(server, **opts)
        assert ds in [c["id"] for c in cat["catalog"]]
        stop = "2026-03-20T02:46:40.000Z"  # 2000 samples at 5 s end at 02:46:35
        out = {}
        for fmt in ("csv", "binary"):
            data, meta = hapiclient.hapi(server, ds, "B_corrected", START, stop, format=fmt, **opts)
            assert meta["parameters"][1]["units"] == "nT"
            out[fmt] = data
        assert out["csv"].shape == (2000,)
        assert np.array_equal(out["csv"]["B_corrected"], out["binary"]["B_corrected"])
        _, b_ref = _parse_csv(ref.split("\n", 1)[1], 3)  # without its header line
        assert np.max(np.abs(out["binary"]["B_corrected"] - b_ref)) <= CSV_ROUNDING_NT
        t = np.array(
            [iso_to_unix(x.decode() if isinstance(x, bytes) else x) for x in out["binary"]["Time"]]
        )
        assert np.allclose(t, tm.time_unix, atol=1e-3, rtol=0)
        raw, _ = hapiclient.hapi(server, f"{body['name']}/mag_raw", "", START, stop, **opts)
        assert np.array_equal(raw["B_raw"], tm.b_nT)
        logs = srv.stderr_path.read_text() + srv.stdout_path.read_text()
    assert "/hapi/key/***/data" in logs
    assert key not in logs
