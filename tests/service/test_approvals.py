"""Bias approvals: each refusal, the uplink rendering (nT, counts and their rounding, JSON and
CSV), recording the uplink and the on-board bias it leaves."""

from __future__ import annotations

import csv
import io
from decimal import ROUND_HALF_UP, Decimal
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.db.session import write_session
from app.services.approvals import round_half_away
from tests.helpers.api import problem_of
from tests.helpers.estimates import make_result, store
from tests.helpers.factories import T0_UNIX, spacecraft_payload

API = "/api/v1"


def _sc(client: TestClient, admin: dict[str, str], **config: Any) -> int:
    r = client.post(API + "/spacecraft", json=spacecraft_payload(config=config), headers=admin)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _estimate(app: FastAPI, sc: int, **kw: Any) -> int:
    with write_session(app.state.sessionmaker) as s:
        (row,) = store(s, sc, make_result(**kw))
        return int(row.id)


def _approve(client: TestClient, sc: int, est: int, headers: dict[str, str]) -> Any:
    return client.post(
        f"{API}/spacecraft/{sc}/bias/approvals", json={"estimate_id": est}, headers=headers
    )


def _fields(body: dict[str, Any]) -> set[str]:
    return {e["field"] for e in body["errors"]}


def test_refused_when_an_axis_is_invalid(
    client: TestClient, app: FastAPI, admin: dict[str, str], operator: dict[str, str]
) -> None:
    sc = _sc(client, admin)
    est = _estimate(app, sc, valid=(True, False, True))
    body = problem_of(_approve(client, sc, est, operator), 422)
    assert body["type"] == "urn:magbias:problem:approval-refused"
    assert _fields(body) == {"estimate.bias_nT.y"}
    assert "axis y is not valid" in body["detail"]
    assert client.get(f"{API}/spacecraft/{sc}/bias/approvals", headers=operator).json() == []


def test_refused_when_sigma_exceeds_the_limit(
    client: TestClient, app: FastAPI, admin: dict[str, str], operator: dict[str, str]
) -> None:
    sc = _sc(client, admin, estimation={"max_sigma_nT": 5.0})
    est = _estimate(app, sc, sigma=(1.0, 7.5, 5.0))
    body = problem_of(_approve(client, sc, est, operator), 422)
    assert _fields(body) == {"estimate.sigma_nT.y"}
    assert "max_sigma_nT" in body["detail"]
    # the check endpoint gives the same reasons without approving
    chk = client.get(
        f"{API}/spacecraft/{sc}/bias/approvals/check", params={"estimate_id": est}, headers=operator
    ).json()
    assert chk["approvable"] is False and chk["refusals"] == body["errors"]


def test_refused_beyond_the_bias_limit(
    client: TestClient, app: FastAPI, admin: dict[str, str], operator: dict[str, str]
) -> None:
    sc = _sc(client, admin, sensor={"bias_limit_nT": 900.0})
    est = _estimate(app, sc, bias=(1000.0, -800.0, -900.5))
    body = problem_of(_approve(client, sc, est, operator), 422)
    assert _fields(body) == {"estimate.bias_nT.x", "estimate.bias_nT.z"}
    assert "sensor.bias_limit_nT" in body["detail"]


def test_conflicts_roles_and_other_spacecraft(
    client: TestClient,
    app: FastAPI,
    admin: dict[str, str],
    operator: dict[str, str],
    viewer: dict[str, str],
) -> None:
    sc, other = _sc(client, admin), _sc(client, admin)
    est = _estimate(app, sc)
    problem_of(_approve(client, sc, est, viewer), 403)
    problem_of(_approve(client, other, est, operator), 404)
    first = _approve(client, sc, est, operator)
    assert first.status_code == 201, first.text
    again = problem_of(_approve(client, sc, est, operator), 409)
    assert again["approval_id"] == first.json()["id"]


def test_round_half_away_from_zero_against_decimal() -> None:
    for x in (2.5, -2.5, 0.5, -0.5, 1.49999, 1234.5, -1234.5, 0.0, 7.2, -7.7):
        ref = int(Decimal(x).quantize(Decimal(1), rounding=ROUND_HALF_UP))
        assert round_half_away(x) == ref, x
    assert round(2.5) == 2  # why Python's round is not used


def test_uplink_in_nt_and_counts_then_recorded(
    client: TestClient, app: FastAPI, admin: dict[str, str], operator: dict[str, str]
) -> None:
    # 0.5 counts/nT is exact in binary: every product below is an exact half
    sc = _sc(client, admin, sensor={"counts_per_nT": 0.5, "bias_limit_nT": 5000.0})
    est = _estimate(app, sc, bias=(1001.0, -801.0, 5.0), sigma=(1.0, 2.0, 3.0))
    r = _approve(client, sc, est, operator)
    assert r.status_code == 201, r.text
    ap = r.json()
    assert ap["counts"] == [501, -401, 3]  # Python's round would give [500, -400, 2]
    assert ap["rounding"] == "half away from zero"
    assert ap["approved_by"]["name"] == "test-operator" and ap["uplinked"] is False

    u = client.get(
        f"{API}/spacecraft/{sc}/bias/uplink", params={"approval_id": ap["id"]}, headers=operator
    ).json()
    assert u["bias_nT"] == [1001.0, -801.0, 5.0] and u["counts"] == [501, -401, 3]
    assert u["estimate"]["id"] == est and u["estimate"]["method"] == "orbit_geometry"
    assert u["onboard_before_nT"] == [0.0, 0.0, 0.0] and u["residual_nT"] == u["bias_nT"]
    assert u["approved_at"] and u["approved_by"]["name"] == "test-operator"

    c = client.get(
        f"{API}/spacecraft/{sc}/bias/uplink",
        params={"approval_id": ap["id"], "format": "csv"},
        headers=operator,
    )
    assert c.status_code == 200 and c.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(c.text)))
    assert [r["axis"] for r in rows] == ["x", "y", "z"]
    assert [int(r["counts"]) for r in rows] == [501, -401, 3]
    assert [float(r["bias_nT"]) for r in rows] == [1001.0, -801.0, 5.0]
    assert {r["approved_by"] for r in rows} == {"test-operator"}

    eff = T0_UNIX + 2 * 86400.0
    up = client.post(
        f"{API}/spacecraft/{sc}/bias/approvals/{ap['id']}/uplink",
        json={"effective": eff, "note": "CMD 42"},
        headers=operator,
    )
    assert up.status_code == 200, up.text
    assert up.json()["uplinked"] is True and up.json()["effective"].startswith("2026-03-22T00:00")
    problem_of(
        client.post(
            f"{API}/spacecraft/{sc}/bias/approvals/{ap['id']}/uplink",
            json={"effective": eff},
            headers=operator,
        ),
        409,
    )
    problem_of(
        client.post(
            f"{API}/spacecraft/{sc}/bias/approvals/{ap['id']}/uplink",
            json={"effective": "yesterday"},
            headers=operator,
        ),
        422,
    )

    # a later estimate: its uplink removes only what is left after the one on board
    est2 = _estimate(app, sc, bias=(1003.0, -800.0, 4.0), valid_from=eff, valid_to=eff + 86400)
    ap2 = _approve(client, sc, est2, operator).json()
    u2 = client.get(f"{API}/spacecraft/{sc}/bias/uplink", headers=operator).json()
    assert u2["approval_id"] == ap2["id"]
    assert u2["onboard_before_nT"] == [1001.0, -801.0, 5.0]
    assert u2["residual_nT"] == pytest.approx([2.0, 1.0, -1.0], abs=1e-12)
    assert u2["onboard_source"] == {"kind": "uplinks", "approval_id": ap["id"]}
    listed = client.get(f"{API}/spacecraft/{sc}/bias/approvals", headers=operator).json()
    assert [a["id"] for a in listed] == [ap2["id"], ap["id"]]


def test_uplink_without_approval_is_404(
    client: TestClient, admin: dict[str, str], viewer: dict[str, str]
) -> None:
    sc = _sc(client, admin)
    problem_of(client.get(f"{API}/spacecraft/{sc}/bias/uplink", headers=viewer), 404)
    problem_of(
        client.get(
            f"{API}/spacecraft/{sc}/bias/uplink", params={"approval_id": 99}, headers=viewer
        ),
        404,
    )
