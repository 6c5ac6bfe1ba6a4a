"""Geomagnetic indices over HTTP: upload (CSV, GFZ Kp, Kyoto WDC Dst), idempotent replace,
listing, 422 naming the row and field with nothing stored, roles; and a storm day whose indices
are uploaded, estimated by a worker with and without quiet-time selection."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import text

from app.jobs.worker import Worker
from app.settings import Settings
from app.telemetry_io import write_pass_csv
from calib_core import (
    SimulationSpec,
    iso_to_unix,
    schedule_for,
    simulate,
    storm_indices,
    unix_to_iso,
)
from tests.helpers.api import problem_of
from tests.helpers.factories import spacecraft_payload
from tests.service.test_ui_pages import login

CSV = {"Content-Type": "text/csv"}
KP_URL = "/api/v1/indices/kp"
DST_URL = "/api/v1/indices/dst"


def _stored(app: FastAPI) -> int:
    with app.state.sessionmaker() as s:
        return int(s.execute(text("SELECT count(*) FROM geomagnetic_indices")).scalar_one())


def _csv(rows: list[tuple[str, Any]]) -> bytes:
    return ("time,value\n" + "".join(f"{t},{v}\n" for t, v in rows)).encode()


def test_upload_list_and_replace(
    client: TestClient, app: FastAPI, operator: dict[str, str], viewer: dict[str, str]
) -> None:
    day = [
        (f"2026-03-20T{h:02d}:00:00Z", v)
        for h, v in zip(range(0, 24, 3), ["1o", "2+", "3-", "4", "5", "1", "0+", "9o"], strict=True)
    ]
    r = client.put(KP_URL, content=_csv(day), headers={**operator, **CSV})
    assert r.status_code == 200, r.text
    assert r.json() == {
        "kind": "kp",
        "from": "2026-03-20T00:00:00.000Z",
        "to": "2026-03-20T21:00:00.000Z",
        "values": 8,
        "replaced": 0,
        "format": "csv",
    }
    listed = client.get(KP_URL, headers=viewer).json()
    expected = [1, 7 / 3, 8 / 3, 4, 5, 1, 1 / 3, 9]
    assert [x["value"] for x in listed] == pytest.approx(expected, abs=1e-9)
    # the same upload again: same state
    r = client.put(KP_URL, content=_csv(day), headers={**operator, **CSV})
    assert r.json()["replaced"] == 8 and _stored(app) == 8
    # a corrected upload of 06-12: the values inside the span are replaced, the rest kept
    r = client.put(
        KP_URL,
        content=_csv([("2026-03-20T06:00:00Z", 2.0), ("2026-03-20T12:00:00Z", 6.0)]),
        headers={**operator, **CSV},
    )
    assert r.json()["replaced"] == 3  # 06, 09, 12
    listed = client.get(KP_URL, headers=viewer).json()
    assert [x["time"][11:13] for x in listed] == ["00", "03", "06", "12", "15", "18", "21"]
    assert [x["value"] for x in listed][2:4] == [2.0, 6.0]
    window = client.get(
        KP_URL,
        params={"from": "2026-03-20T03:00:00Z", "to": "2026-03-20T12:00:00Z"},
        headers=viewer,
    ).json()
    assert [x["time"][11:13] for x in window] == ["03", "06", "12"]
    assert client.get(DST_URL, headers=viewer).json() == []  # kinds are separate


def test_bad_rows_answer_422_naming_row_and_field_and_store_nothing(
    client: TestClient, app: FastAPI, operator: dict[str, str]
) -> None:
    good = ("2026-03-20T00:00:00Z", -20)
    cases: list[tuple[bytes, int | None, str]] = [
        (_csv([good, ("2026-03-20T01:00:00Z", "abc")]), 2, "value"),
        (_csv([good, ("yesterday", -10)]), 2, "time"),
        (_csv([good, ("2026-03-20T01:30:00Z", -10)]), 2, "time"),  # off the hourly grid
        (_csv([good, ("2026-03-20T00:00:00Z", -10)]), 2, "time"),  # repeated
        (_csv([good, ("2026-03-20T02:00:00Z", -5000)]), 2, "value"),  # out of range
        (_csv([good, ("2026-03-20T02:00:00Z", "nan")]), 2, "value"),
        (b"when,dst\n2026-03-20T00:00:00Z,-3\n", 1, "header"),
        (b"time,value\n", None, "body"),
    ]
    for body, row, field in cases:
        r = client.put(DST_URL, content=body, headers={**operator, **CSV})
        p = problem_of(r, 422)
        assert p["errors"][0]["row"] == row and p["errors"][0]["field"] == field, p
        assert _stored(app) == 0
    p = problem_of(client.put("/api/v1/indices/ae", content=_csv([good]), headers=operator), 422)
    assert _stored(app) == 0 and p["status"] == 422


def test_roles(client: TestClient, admin: dict[str, str], viewer: dict[str, str]) -> None:
    body = _csv([("2026-03-20T00:00:00Z", 1)])
    problem_of(client.put(KP_URL, content=body, headers=CSV), 401)
    problem_of(client.put(KP_URL, content=body, headers={**viewer, **CSV}), 403)
    assert client.put(KP_URL, content=body, headers={**admin, **CSV}).status_code == 200
    problem_of(client.get(KP_URL), 401)
    assert len(client.get(KP_URL, headers=viewer).json()) == 1


GFZ_KP = """# PURPOSE: This file distributes the geomagnetic planetary three-hour index Kp
#
# YYY MM DD hh.h hh._m days days_m Kp ap D
2026 03 20 00.0 01.50 34046.00000 34046.06250  2.333    9 1
2026 03 20 03.0 04.50 34046.12500 34046.18750  5.000   48 1
2026 03 20 06.0 07.50 34046.25000 34046.31250 -1.000   -1 0
"""


def _wdc_line(year: int, month: int, day: int, base: int, hourly: list[int]) -> str:
    cells = "".join(f"{v:4d}" for v in hourly)
    mean = 9999
    line = f"DST{year % 100:02d}{month:02d}*{day:02d}  X2{year // 100:02d}{base:4d}{cells}{mean:4d}"
    assert len(line) == 120
    return line


def test_gfz_kp_and_kyoto_dst_formats(
    client: TestClient, operator: dict[str, str], viewer: dict[str, str]
) -> None:
    r = client.put(
        KP_URL, content=GFZ_KP.encode(), headers={**operator, "Content-Type": "text/plain"}
    )
    assert r.status_code == 200, r.text
    assert r.json()["format"] == "gfz" and r.json()["values"] == 2  # the -1 row is not observed
    listed = client.get(KP_URL, headers=viewer).json()
    assert listed == [
        {"time": "2026-03-20T00:00:00.000Z", "value": 2.333},
        {"time": "2026-03-20T03:00:00.000Z", "value": 5.0},
    ]
    hourly = [-5, -7, -12, -30] + [9999] * 2 + list(range(-10, -28, -1))
    body = _wdc_line(2026, 3, 20, 0, hourly) + "\n" + _wdc_line(2026, 3, 21, -1, [10] * 24) + "\n"
    r = client.put(
        DST_URL, content=body.encode(), headers={**operator, "Content-Type": "text/plain"}
    )
    assert r.status_code == 200, r.text
    assert r.json()["format"] == "wdc" and r.json()["values"] == 22 + 24
    listed = client.get(DST_URL, headers=viewer).json()
    assert listed[0] == {"time": "2026-03-20T00:00:00.000Z", "value": -5.0}
    assert listed[3] == {"time": "2026-03-20T03:00:00.000Z", "value": -30.0}
    assert listed[4]["time"] == "2026-03-20T06:00:00.000Z"  # hours 05 and 06 (9999) missing
    assert listed[22] == {"time": "2026-03-21T00:00:00.000Z", "value": -90.0}  # -100 + 10
    bad = _wdc_line(2026, 3, 22, 0, [1] * 24)
    bad = bad[:24] + "  x1" + bad[28:]
    p = problem_of(client.put(DST_URL, content=bad.encode(), headers=operator), 422)
    assert p["errors"][0] == {"row": 1, "field": "hour 2", "message": "'  x1' is not an integer"}
    bad_month = GFZ_KP.replace("2026 03 20 03.0", "2026 13 20 03.0")
    p = problem_of(client.put(KP_URL, content=bad_month.encode(), headers=operator), 422)
    assert (p["errors"][0]["row"], p["errors"][0]["field"]) == (5, "time")
    assert len(client.get(KP_URL, headers=viewer).json()) == 2  # unchanged


STORM_START = iso_to_unix("2026-03-20T00:00:00Z")


def test_storm_day_uploaded_indices_select_the_quiet_remainder(
    client: TestClient,
    app: FastAPI,
    settings: Settings,
    admin: dict[str, str],
    operator: dict[str, str],
    viewer: dict[str, str],
    keys: dict[str, str],
) -> None:
    spec = SimulationSpec(
        start_unix=STORM_START,
        hours=24.0,
        step_s=30.0,
        schedule=schedule_for("mixed"),
        seed=2,
        storm_nT=300.0,
        storm_start_h=6.0,
        storm_hours=9.0,
    )
    sim = simulate(spec)
    (tk, kp), (td, dst) = storm_indices(spec)
    for url, t, v in ((KP_URL, tk, kp), (DST_URL, td, dst)):
        rows = [(unix_to_iso(float(a)), f"{b:.3f}") for a, b in zip(t, v, strict=True)]
        assert client.put(url, content=_csv(rows), headers={**operator, **CSV}).status_code == 200
    payload = spacecraft_payload(norad_id=sim.tle.norad_id, tle=[sim.tle.line1, sim.tle.line2])
    sc = client.post("/api/v1/spacecraft", json=payload, headers=admin).json()["id"]
    r = client.post(
        f"/api/v1/spacecraft/{sc}/passes",
        content=write_pass_csv(sim.telemetry),
        headers={**operator, **CSV},
    )
    assert r.status_code == 201, r.text
    url = f"/api/v1/spacecraft/{sc}/estimations"
    body = {"method": "twostep", "from": spec.start_unix, "to": spec.start_unix + 86_400}
    quiet_cfg = {"estimation": {"selection": {"kp_max": 2.0, "dst_abs_max_nT": 30.0}}}
    jobs = [
        client.post(url, json=body, headers=operator).json()["job_id"],
        client.post(url, json={**body, "config": quiet_cfg}, headers=operator).json()["job_id"],
    ]
    w = Worker(app.state.sessionmaker, settings.model_copy(update={"job_retry_base_s": 0.0}))
    while w.run_once():
        pass
    plain, quiet = (client.get(f"/api/v1/jobs/{j}", headers=viewer).json() for j in jobs)
    assert plain["status"] == quiet["status"] == "succeeded", (plain, quiet)
    plain_r, quiet_r = plain["result"], quiet["result"]
    assert plain_r["selection"] is None
    sel = quiet_r["selection"]
    assert set(sel) == {"kp_max", "dst_abs_max_nT"}
    assert sel["dst_abs_max_nT"]["applied"] is True and sel["kp_max"]["applied"] is True
    t = sim.telemetry.time_unix
    in_storm = (t >= spec.start_unix + 6 * 3600) & (t < spec.start_unix + 15 * 3600)
    assert sel["dst_abs_max_nT"]["samples_removed"] == int(in_storm.sum())
    assert [(s["from"], s["to"]) for s in sel["dst_abs_max_nT"]["removed_spans"]] == [
        ("2026-03-20T06:00:00.000Z", "2026-03-20T14:59:30.000Z")
    ]
    truth = sim.bias_true_nT[-1]
    err_plain = float(np.linalg.norm(np.asarray(plain_r["bias_nT"]) - truth))
    err_quiet = float(np.linalg.norm(np.asarray(quiet_r["bias_nT"]) - truth))
    # measured: about 15 nT without selection, about 3 nT on the quiet remainder
    assert err_quiet < err_plain / 2 and err_quiet < 8.0, (err_plain, err_quiet)
    # the dashboard lists the spans the latest estimate (the quiet one) excluded
    assert login(client, keys["viewer"]).status_code == 303
    html = client.get(f"/ui/spacecraft/{sc}").text
    section = html[html.index('id="selection"') : html.index('id="history"')]
    assert "<code>dst_abs_max_nT</code>" in section and "<code>kp_max</code>" in section
    assert "2026-03-20T06:00:00.000Z – 2026-03-20T14:59:30.000Z" in section
    assert "not applied" not in section
