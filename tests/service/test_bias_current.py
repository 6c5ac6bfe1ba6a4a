"""Stored estimates: acceptance, the current bias composed per axis, the bias change alert
(in history and /metrics) and the history in JSON and CSV."""

from __future__ import annotations

import csv
import io
import math

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.db.session import write_session
from calib_core import unix_to_iso
from tests.helpers.api import problem_of
from tests.helpers.estimates import HOUR_S, make_result, store
from tests.helpers.factories import T0_UNIX, spacecraft_payload

DAY_S = 24 * HOUR_S


def _sc(client: TestClient, admin: dict[str, str]) -> int:
    r = client.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def day(k: int) -> dict[str, float]:
    """Validity of the k-th day."""
    return {"valid_from": T0_UNIX + k * DAY_S, "valid_to": T0_UNIX + (k + 1) * DAY_S}


def test_current_bias_composed_per_axis(
    client: TestClient, app: FastAPI, admin: dict[str, str], viewer: dict[str, str]
) -> None:
    sc = _sc(client, admin)
    problem_of(client.get(f"/api/v1/spacecraft/{sc}/bias/current", headers=viewer), 404)
    with write_session(app.state.sessionmaker) as s:
        e1, e2, e3, e4 = (
            r.id
            for r in store(
                s,
                sc,
                make_result(bias=(1001, -801, 601), sigma=(1, 2, 3), valid=(1, 1, 1), **day(0)),
                make_result(bias=(1002, -9999, 602), sigma=(4, 5, 6), valid=(1, 0, 1), **day(1)),
                # newest, but z only
                make_result(method="twostep", bias=(5, 5, 603), valid=(0, 0, 1), **day(2)),
                # not accepted (no valid axis): ignored although newest
                make_result(bias=(7, 7, 7), valid=(0, 0, 0), **day(3)),
            )
        )
    r = client.get(f"/api/v1/spacecraft/{sc}/bias/current", headers=viewer)
    assert r.status_code == 200, r.text
    cur = r.json()
    assert cur["estimate_id"] == e3 and cur["method"] == "twostep"
    assert cur["bias_nT"] == [1002, -801, 603]
    assert cur["sigma_nT"] == [4, 2, 2]
    assert cur["valid_axes"] == [True, True, True]
    assert [a["estimate_id"] for a in cur["axis_sources"]] == [e2, e1, e3]
    assert cur["axis_sources"][1] == {
        "estimate_id": e1,
        "epoch": unix_to_iso(T0_UNIX + DAY_S),
        "method": "orbit_geometry",
    }
    # the other result fields are the latest accepted estimate's
    assert cur["epoch"] == unix_to_iso(T0_UNIX + 3 * DAY_S) and cur["windows"] == 10
    hist = client.get(f"/api/v1/spacecraft/{sc}/bias/history", headers=viewer).json()
    assert [(h["id"], h["accepted"]) for h in hist] == [
        (e1, True),
        (e2, True),
        (e3, True),
        (e4, False),
    ]


def test_axis_no_estimate_determines_is_not_valid(
    client: TestClient, app: FastAPI, admin: dict[str, str], viewer: dict[str, str]
) -> None:
    sc = _sc(client, admin)
    with write_session(app.state.sessionmaker) as s:
        (e,) = store(s, sc, make_result(bias=(10, 2714, 1030), valid=(1, 0, 0), **day(0)))
    cur = client.get(f"/api/v1/spacecraft/{sc}/bias/current", headers=viewer).json()
    assert cur["valid_axes"] == [True, False, False]
    assert cur["bias_nT"] == [10, 2714, 1030]  # for information only
    assert cur["axis_sources"] == [
        {"estimate_id": e.id, "epoch": unix_to_iso(T0_UNIX + DAY_S), "method": "orbit_geometry"},
        None,
        None,
    ]


def test_bias_change_alert(
    client: TestClient, app: FastAPI, admin: dict[str, str], viewer: dict[str, str]
) -> None:
    sc = _sc(client, admin)
    base = {"sigma": (2.0, 2.0, 2.0), "valid": (1, 1, 1)}
    with write_session(app.state.sessionmaker) as s:
        (a,) = store(s, sc, make_result(bias=(1000, -800, 600), **base, **day(0)))
        # x moves by 30 nT = 10.6 combined sigmas, y by 10 nT = 3.5 sigmas (under 5)
        (b,) = store(s, sc, make_result(bias=(1030, -790, 600), **base, **day(1)))
        # within 5 sigmas of b
        (c,) = store(s, sc, make_result(bias=(1031, -791, 601), **base, **day(2)))
        # z jumps, but z is not valid in d: nothing to compare
        (d,) = store(
            s, sc, make_result(bias=(1031, -791, 9000), sigma=(2, 2, 2), valid=(1, 1, 0), **day(3))
        )
        # another method far from the orbit_geometry estimates: not compared with them
        (e,) = store(s, sc, make_result(method="twostep", bias=(0, 0, 0), **base, **day(4)))
        # a threshold of 0.2 sigma flags what 5 sigma does not
        (f,) = store(s, sc, make_result(bias=(1032, -791, 601), **base, **day(5)), alert_sigma=0.2)
    assert [x.alert for x in (a, b, c, d, e, f)] == [False, True, False, False, False, True]
    assert a.alert_detail is None and e.alert_detail is None
    detail = b.alert_detail
    assert detail is not None
    assert detail["previous_estimate_id"] == a.id and detail["axes"] == ["x"]
    assert detail["threshold_sigma"] == 5.0
    assert detail["difference_nT"] == [30.0, 10.0, 0.0]
    assert detail["difference_sigma"][0] == pytest.approx(30 / math.sqrt(8), rel=1e-12)
    assert d.alert_detail is not None and d.alert_detail["difference_nT"][2] is None
    assert f.alert_detail is not None and f.alert_detail["previous_estimate_id"] == d.id

    hist = client.get(f"/api/v1/spacecraft/{sc}/bias/history", headers=viewer).json()
    assert [h["alert"] for h in hist] == [False, True, False, False, False, True]
    m = client.get("/metrics", headers=viewer).text
    assert f'magbias_bias_alerts_total{{spacecraft_id="{sc}"}} 2.0' in m


def test_same_job_estimates_are_not_compared(
    client: TestClient, app: FastAPI, admin: dict[str, str]
) -> None:
    sc = _sc(client, admin)
    with write_session(app.state.sessionmaker) as s:
        from app.db import queue

        job = queue.enqueue(s, kind="estimation", spacecraft_id=sc, params={}, max_attempts=1)
        (a,) = store(s, sc, make_result(bias=(1000, -800, 600), **day(0)), job_id=job.id)
        # estimates of one job are never compared with each other
        (b,) = store(s, sc, make_result(bias=(1100, -800, 600), **day(0)), job_id=job.id)
        # another job compares with the latest of that job
        (c,) = store(s, sc, make_result(bias=(1000, -800, 600), **day(0)))
    assert (a.alert, b.alert, c.alert) == (False, False, True)
    assert c.alert_detail is not None and c.alert_detail["previous_estimate_id"] == b.id


def test_history_filters_and_csv(
    client: TestClient, app: FastAPI, admin: dict[str, str], viewer: dict[str, str]
) -> None:
    sc = _sc(client, admin)
    with write_session(app.state.sessionmaker) as s:
        rows = store(
            s,
            sc,
            *(
                make_result(bias=(1000 + k, -800, 600), sigma=(1.5, 2, 2.5), **day(k))
                for k in range(4)
            ),
        )
    ids = [r.id for r in rows]
    url = f"/api/v1/spacecraft/{sc}/bias/history"
    frm, to = unix_to_iso(T0_UNIX + 2 * DAY_S), T0_UNIX + 3 * DAY_S
    got = client.get(url, params={"from": frm, "to": to}, headers=viewer).json()
    assert [g["id"] for g in got] == ids[1:3]
    g = got[0]
    assert g["epoch"] == unix_to_iso(T0_UNIX + 2 * DAY_S) == g["valid_to"]
    assert g["valid_from"] == unix_to_iso(T0_UNIX + DAY_S)
    assert (g["bias_nT"], g["sigma_nT"], g["valid_axes"]) == (
        [1001, -800, 600],
        [1.5, 2, 2.5],
        [True, True, True],
    )
    for r in (
        client.get(url, params={"format": "csv"}, headers=viewer),
        client.get(url, headers={**viewer, "Accept": "text/csv"}),
    ):
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
        table = list(csv.DictReader(io.StringIO(r.text)))
        assert [int(t["id"]) for t in table] == ids
        assert [float(t["bias_x_nT"]) for t in table] == [1000, 1001, 1002, 1003]
        assert table[0]["sigma_z_nT"] == "2.5" and table[0]["valid_y"] == "true"
        assert table[0]["accepted"] == "true" and table[0]["alert"] == "false"
        assert table[0]["job_id"] == "" and table[0]["method"] == "orbit_geometry"
    problem_of(client.get(url, params={"from": "yesterday"}, headers=viewer), 422)
    problem_of(client.get(url, params={"from": 10, "to": 5}, headers=viewer), 422)
    problem_of(client.get("/api/v1/spacecraft/999/bias/history", headers=viewer), 404)
    problem_of(client.get(url), 401)


def test_non_finite_and_numpy_values_are_stored_as_json(
    client: TestClient, app: FastAPI, admin: dict[str, str], viewer: dict[str, str]
) -> None:
    import numpy as np

    sc = _sc(client, admin)
    r = make_result(bias=(1000, float("nan"), 600), valid=(1, 0, 1), **day(0))
    r.residual_rms_nT = float("nan")
    r.diagnostics = {"scatter_nT": np.array([1.5, np.nan]), "n": np.int64(7)}
    with write_session(app.state.sessionmaker) as s:
        (row,) = store(s, sc, r)
    got = client.get(f"/api/v1/spacecraft/{sc}/bias/current", headers=viewer).json()
    assert got["estimate_id"] == row.id
    assert got["bias_nT"] == [1000, None, 600] and got["residual_rms_nT"] is None
    assert got["diagnostics"] == {"scatter_nT": [1.5, None], "n": 7}
