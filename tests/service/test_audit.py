"""The audit log: an entry for every kind of write (who, what, when, from where), filters,
admin only, failed writes and reads not recorded, never a secret."""

from __future__ import annotations

import json
import time

from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.db.session import write_session
from tests.helpers.api import problem_of
from tests.helpers.estimates import make_result, store
from tests.helpers.factories import pass_csv, spacecraft_payload, tle_variant

API = "/api/v1"
CSV = {"Content-Type": "text/csv"}


def _entries(client: TestClient, admin: dict[str, str], **params: object) -> list[dict]:
    r = client.get(API + "/audit", params={"limit": 1000, **params}, headers=admin)
    assert r.status_code == 200, r.text
    return list(r.json())


def test_every_kind_of_write_is_recorded(
    client: TestClient,
    app: FastAPI,
    keys: dict[str, str],
    admin: dict[str, str],
    operator: dict[str, str],
    viewer: dict[str, str],
) -> None:
    t_start = time.time() - 1
    sc = client.post(API + "/spacecraft", json=spacecraft_payload(), headers=admin).json()["id"]
    assert (
        client.patch(
            f"{API}/spacecraft/{sc}",
            json={"config": {"sensor": {"counts_per_nT": 2.0}}},
            headers=admin,
        ).status_code
        == 200
    )
    assert (
        client.post(
            f"{API}/spacecraft/{sc}/tles", json={"tle": tle_variant(265.5)}, headers=operator
        ).status_code
        == 201
    )
    p = client.post(
        f"{API}/spacecraft/{sc}/passes", content=pass_csv(n=20), headers={**operator, **CSV}
    )
    assert p.status_code == 201, p.text
    job = client.post(f"{API}/spacecraft/{sc}/estimations", json={}, headers=operator)
    assert job.status_code == 202, job.text
    with write_session(app.state.sessionmaker) as s:
        (est,) = store(s, sc, make_result())
    ap = client.post(
        f"{API}/spacecraft/{sc}/bias/approvals", json={"estimate_id": est.id}, headers=operator
    ).json()
    assert (
        client.post(
            f"{API}/spacecraft/{sc}/bias/approvals/{ap['id']}/uplink",
            json={"effective": "2026-03-22T00:00:00Z"},
            headers=operator,
        ).status_code
        == 200
    )
    new_key = client.post(API + "/keys", json={"name": "temp", "role": "viewer"}, headers=admin)
    assert new_key.status_code == 201
    kid = new_key.json()["id"]
    assert client.delete(f"{API}/keys/{kid}", headers=admin).status_code == 200
    # reads and refused writes leave no entry
    client.get(f"{API}/spacecraft/{sc}", headers=viewer)
    problem_of(client.post(API + "/spacecraft", json=spacecraft_payload(), headers=viewer), 403)

    rows = _entries(client, admin)
    actions = [r["action"] for r in reversed(rows)]
    assert actions == [
        "spacecraft.create",
        "spacecraft.update",
        "tle.add",
        "pass.upload",
        "estimation.start",
        "approval.create",
        "uplink.record",
        "key.create",
        "key.revoke",
    ]
    by = {r["action"]: r for r in rows}
    assert by["spacecraft.create"]["spacecraft_id"] == sc
    assert by["spacecraft.create"]["key"]["name"] == "test-admin"
    assert by["pass.upload"]["key"]["name"] == "test-operator"
    assert by["pass.upload"]["target"] == {"spacecraft_id": sc, "id": p.json()["id"]}
    assert by["estimation.start"]["target"]["job_id"] == job.json()["job_id"]
    assert by["uplink.record"]["target"] == {
        "spacecraft_id": sc,
        "approval_id": ap["id"],
        "id": ap["id"],
        "estimate_id": est.id,
    }
    assert by["key.revoke"]["target"]["key_id"] == kid
    assert by["pass.upload"]["route"] == "/api/v1/spacecraft/{spacecraft_id}/passes"
    assert all(r["client"] == "testclient" and r["status"] < 400 for r in rows)
    assert all(r["at"] and r["request_id"] for r in rows)
    assert all(t_start <= _unix(r["at"]) <= time.time() + 1 for r in rows)
    # never a secret: neither the keys used nor the one created
    text = json.dumps(rows)
    assert new_key.json()["key"] not in text
    assert not any(k in text for k in keys.values())

    # filters
    assert [r["action"] for r in _entries(client, admin, action="tle.add")] == ["tle.add"]
    ops = _entries(client, admin, key_id=by["tle.add"]["key"]["id"])
    assert {r["key"]["name"] for r in ops} == {"test-operator"} and len(ops) == 5
    assert _entries(client, admin, to=t_start) == []
    assert len(_entries(client, admin, **{"from": t_start, "spacecraft_id": sc})) == 7
    problem_of(client.get(API + "/audit", headers=operator), 403)
    problem_of(client.get(API + "/audit", params={"from": "soon"}, headers=admin), 422)


def _unix(iso: str) -> float:
    from calib_core import iso_to_unix

    return iso_to_unix(iso)
