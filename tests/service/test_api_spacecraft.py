"""Spacecraft registry and TLE history through the HTTP API (both databases)."""

from __future__ import annotations

from fastapi.testclient import TestClient

from app.spacecraft_config import SpacecraftConfig
from calib_core import parse_tle
from tests.helpers.api import problem_of, table_counts
from tests.helpers.factories import TLE_ISS, spacecraft_payload, tle_variant

SC = "/api/v1/spacecraft"


def test_create_stores_full_normalised_config(client: TestClient, admin, viewer) -> None:
    body = spacecraft_payload(config={"estimation": {"orbit_geometry": {"poly_degree": 2}}})
    r = client.post(SC, json=body, headers=admin)
    assert r.status_code == 201, r.text
    sc = r.json()
    want = SpacecraftConfig.model_validate(
        {"estimation": {"orbit_geometry": {"poly_degree": 2}}}
    ).model_dump(mode="json")
    assert sc["config"] == want
    assert sc["config"]["estimation"]["schedule"] == "0 2 * * *"  # a default filled in
    assert sc["tle"] == TLE_ISS
    assert sc["tle_epoch"] == parse_tle(*TLE_ISS).epoch_iso
    assert sc["warnings"] == []
    got = client.get(f"{SC}/{sc['id']}", headers=viewer).json()
    assert got["config"] == want and got["name"] == body["name"]


def test_duplicate_name_is_409(client: TestClient, admin) -> None:
    body = spacecraft_payload()
    assert client.post(SC, json=body, headers=admin).status_code == 201
    p = problem_of(client.post(SC, json=body, headers=admin), 409)
    assert body["name"] in p["detail"]


def test_invalid_config_names_the_field_and_stores_nothing(client: TestClient, app, admin) -> None:
    bad = spacecraft_payload(config={"estimation": {"orbit_geometry": {"poly_degree": 9}}})
    p = problem_of(client.post(SC, json=bad, headers=admin), 422)
    assert p["errors"][0]["field"] == "config.estimation.orbit_geometry.poly_degree"
    bad = spacecraft_payload(config={"mount": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]})
    p = problem_of(client.post(SC, json=bad, headers=admin), 422)
    assert p["errors"][0]["field"] == "config.mount"
    bad = spacecraft_payload(config={"nope": 1})
    p = problem_of(client.post(SC, json=bad, headers=admin), 422)
    assert p["errors"][0]["field"] == "config.nope"
    assert table_counts(app)["spacecraft"] == 0


def test_request_validation_is_problem_json_with_field(client: TestClient, admin) -> None:
    p = problem_of(client.post(SC, json={"name": "x"}, headers=admin), 422)
    assert any(e["field"] == "body.norad_id" for e in p["errors"])
    p = problem_of(client.get(SC, params={"limit": 5000}, headers=admin), 422)
    assert p["errors"][0]["field"] == "query.limit"


def test_malformed_tle_and_bad_checksum_are_422(client: TestClient, app, admin) -> None:
    bad_sum = [TLE_ISS[0][:-1] + str((int(TLE_ISS[0][-1]) + 1) % 10), TLE_ISS[1]]
    p = problem_of(client.post(SC, json=spacecraft_payload(tle=bad_sum), headers=admin), 422)
    assert "checksum" in p["detail"]
    short = [TLE_ISS[0][:60], TLE_ISS[1]]
    p = problem_of(client.post(SC, json=spacecraft_payload(tle=short), headers=admin), 422)
    assert "69 characters" in p["detail"]
    p = problem_of(client.post(SC, json=spacecraft_payload(tle=[TLE_ISS[0]]), headers=admin), 422)
    assert table_counts(app) == {"spacecraft": 0, "tles": 0, "passes": 0, "pass_data": 0}


def test_catalogue_number_mismatch_is_accepted_with_warning(client: TestClient, admin) -> None:
    r = client.post(SC, json=spacecraft_payload(norad_id=99999), headers=admin)
    assert r.status_code == 201
    w = r.json()["warnings"]
    assert len(w) == 1 and "25544" in w[0] and "99999" in w[0]


def test_patch_is_json_merge_patch(client: TestClient, admin) -> None:
    sc = client.post(SC, json=spacecraft_payload(), headers=admin).json()
    patch = {
        "name": "RENAMED-" + sc["name"],
        "config": {"estimation": {"per_mode": True}, "sensor_range_nT": 65000},
    }
    r = client.patch(
        f"{SC}/{sc['id']}",
        content=__import__("json").dumps(patch),
        headers={**admin, "Content-Type": "application/merge-patch+json"},
    )
    assert r.status_code == 200, r.text
    got = r.json()
    assert got["name"] == patch["name"]
    assert got["config"]["estimation"]["per_mode"] is True
    assert got["config"]["sensor_range_nT"] == 65000
    # untouched siblings survive the merge
    assert (
        got["config"]["estimation"]["orbit_geometry"]
        == sc["config"]["estimation"]["orbit_geometry"]
    )
    # null removes the key: the default applies again
    r = client.patch(f"{SC}/{sc['id']}", json={"config": {"sensor_range_nT": None}}, headers=admin)
    assert r.json()["config"]["sensor_range_nT"] == 100000
    p = problem_of(
        client.patch(
            f"{SC}/{sc['id']}", json={"config": {"estimation": {"method": "x"}}}, headers=admin
        ),
        422,
    )
    assert p["errors"][0]["field"] == "config.estimation.method"
    # the failed patch changed nothing
    assert client.get(f"{SC}/{sc['id']}", headers=admin).json()["config"] == r.json()["config"]


def test_patch_to_taken_name_is_409(client: TestClient, admin) -> None:
    a = client.post(SC, json=spacecraft_payload(), headers=admin).json()
    b = client.post(SC, json=spacecraft_payload(), headers=admin).json()
    problem_of(client.patch(f"{SC}/{b['id']}", json={"name": a["name"]}, headers=admin), 409)


def test_tle_history_is_kept_and_idempotent(client: TestClient, admin, operator) -> None:
    sc = client.post(SC, json=spacecraft_payload(), headers=admin).json()
    later = tle_variant(265.25)
    r = client.post(f"{SC}/{sc['id']}/tles", json={"tle": later}, headers=operator)
    assert r.status_code == 201, r.text
    first = r.json()
    assert first["epoch"] == parse_tle(*later).epoch_iso
    again = client.post(f"{SC}/{sc['id']}/tles", json={"tle": later}, headers=operator)
    assert again.status_code == 200 and again.json()["id"] == first["id"]
    hist = client.get(f"{SC}/{sc['id']}/tles", headers=operator)
    assert hist.headers["X-Total-Count"] == "2"
    assert [t["tle"] for t in hist.json()] == [TLE_ISS, later]
    # the spacecraft shows the newest epoch
    assert client.get(f"{SC}/{sc['id']}", headers=admin).json()["tle"] == later
    other = tle_variant(266.0, norad=11111)
    r = client.post(f"{SC}/{sc['id']}/tles", json={"tle": other}, headers=operator)
    assert r.status_code == 201 and "11111" in r.json()["warnings"][0]
    bad = [later[0], later[1][:-1] + str((int(later[1][-1]) + 3) % 10)]
    problem_of(client.post(f"{SC}/{sc['id']}/tles", json={"tle": bad}, headers=operator), 422)


def test_list_is_paginated_with_total(client: TestClient, admin, viewer) -> None:
    ids = [client.post(SC, json=spacecraft_payload(), headers=admin).json()["id"] for _ in range(5)]
    r = client.get(SC, params={"limit": 2, "offset": 1}, headers=viewer)
    assert r.status_code == 200
    assert r.headers["X-Total-Count"] == "5"
    assert [s["id"] for s in r.json()] == ids[1:3]
    assert [s["id"] for s in client.get(SC, headers=viewer).json()] == ids


def test_unknown_spacecraft_is_404(client: TestClient, viewer, operator) -> None:
    problem_of(client.get(f"{SC}/999", headers=viewer), 404)
    problem_of(client.get(f"{SC}/999/tles", headers=viewer), 404)
    problem_of(client.post(f"{SC}/999/tles", json={"tle": TLE_ISS}, headers=operator), 404)
    p = problem_of(client.get("/api/v1/nowhere", headers=viewer), 404)
    assert p["type"] == "about:blank"


def test_list_shows_each_newest_tle(client: TestClient, admin) -> None:
    a = client.post(SC, json=spacecraft_payload(), headers=admin).json()
    b = client.post(SC, json=spacecraft_payload(tle=None), headers=admin).json()
    c = client.post(SC, json=spacecraft_payload(tle=tle_variant(270.0)), headers=admin).json()
    newer, older = tle_variant(268.5), tle_variant(200.0)
    for lines in (newer, older):
        assert client.post(f"{SC}/{a['id']}/tles", json={"tle": lines}, headers=admin).is_success
    got = {s["id"]: s["tle"] for s in client.get(SC, headers=admin).json()}
    assert got == {a["id"]: newer, b["id"]: None, c["id"]: tle_variant(270.0)}
