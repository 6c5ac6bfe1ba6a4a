"""OMM element sets through the HTTP API: JSON, XML and KVN bodies, large catalogue numbers,
errors naming the field, the history showing both kinds, the estimator's element sets."""

from __future__ import annotations

import json

import numpy as np
from fastapi.testclient import TestClient

from app.services import spacecraft as sc_svc
from calib_core import parse_tle, propagate
from tests.helpers.api import problem_of, table_counts
from tests.helpers.omm_samples import L1, L2, gp_json, omm_kvn, omm_xml

SC = "/api/v1/spacecraft"


def test_create_with_an_omm_object_and_list_the_history(client: TestClient, admin) -> None:
    body = {"name": "ISS", "norad_id": 25544, "omm": gp_json()}
    r = client.post(SC, json=body, headers=admin)
    assert r.status_code == 201, r.text
    sc = r.json()
    assert sc["tle_epoch"] == "2008-09-20T12:25:40.104Z" and sc["warnings"] == []
    # a TLE added next to it: the history shows both kinds, oldest epoch first
    later = gp_json(EPOCH="2008-09-21T00:00:00.000000", ELEMENT_SET_NO=300)
    r = client.post(f"{SC}/{sc['id']}/tles", json={"omm": later}, headers=admin)
    assert r.status_code == 201, r.text
    assert r.json()["kind"] == "omm" and r.json()["element_set_no"] == 300
    r = client.post(f"{SC}/{sc['id']}/tles", json={"tle": [L1, L2]}, headers=admin)
    # the first OMM exports to exactly this TLE: it is that stored record
    assert r.status_code == 200 and r.json()["kind"] == "omm"
    hist = client.get(f"{SC}/{sc['id']}/tles", headers=admin).json()
    assert [(h["kind"], h["element_set_no"]) for h in hist] == [("omm", 292), ("omm", 300)]
    assert hist[0]["omm"]["MEAN_MOTION"] == 15.72125391
    assert hist[0]["tle"][0][:7] == "1 25544"


def test_raw_xml_and_kvn_bodies(client: TestClient, admin, operator) -> None:
    r = client.post(SC, content=omm_xml(), headers={**admin, "Content-Type": "application/xml"})
    assert r.status_code == 201, r.text
    sc = r.json()
    assert sc["name"] == "ISS (ZARYA)" and sc["norad_id"] == 25544
    h = {**operator, "Content-Type": "text/plain"}
    r = client.post(f"{SC}/{sc['id']}/tles", content=omm_kvn(), headers=h)
    assert r.status_code == 200  # the same element set as the XML one
    two = omm_kvn().replace("292", "293") + omm_kvn().replace("12:25:40", "18:00:00")
    r = client.post(f"{SC}/{sc['id']}/tles", content=two, headers=h)
    assert r.status_code == 201 and len(r.json()) == 2


def test_catalogue_number_beyond_tle_end_to_end(client: TestClient, app, admin) -> None:
    norad = 1_234_567
    r = client.post(
        SC,
        content=omm_xml(norad),
        params={"name": "BIG"},
        headers={**admin, "Content-Type": "application/xml"},
    )
    assert r.status_code == 201, r.text
    sc = r.json()
    assert sc["norad_id"] == norad and sc["tle"] is None and sc["warnings"] == []
    (rec,) = client.get(f"{SC}/{sc['id']}/tles", headers=admin).json()
    assert rec["norad_id"] == norad and rec["tle"] is None and rec["kind"] == "omm"
    # the element sets the estimators receive propagate like the TLE of the same elements
    with app.state.sessionmaker() as s:
        (el,) = sc_svc.tles(s, sc["id"])
    assert el.norad_id == norad
    tle = parse_tle(L1, L2)
    t = tle.epoch_unix + np.linspace(0.0, 86400.0, 97)
    r1, _, _ = propagate([el], t)
    r2, _, _ = propagate([tle], t)
    assert np.max(np.linalg.norm(r1 - r2, axis=1)) < 5e-6  # km


def test_malformed_omm_is_422_naming_the_field(client: TestClient, app, admin) -> None:
    body = {"name": "X", "norad_id": 1, "omm": gp_json(INCLINATION="steep")}
    p = problem_of(client.post(SC, json=body, headers=admin), 422)
    assert p["errors"][0]["field"] == "omm.INCLINATION"
    body = {"name": "X", "norad_id": 1, "omm": [gp_json(), gp_json(EPOCH=None)]}
    p = problem_of(client.post(SC, json=body, headers=admin), 422)
    assert p["errors"][0]["field"] == "omm[1].EPOCH"
    h = {**admin, "Content-Type": "text/plain"}
    p = problem_of(client.post(SC, content=omm_kvn().replace("BSTAR", "BSTUR"), headers=h), 422)
    assert p["errors"][0]["field"] == "body.BSTAR"
    h = {**admin, "Content-Type": "application/xml"}
    p = problem_of(client.post(SC, content="<ndm><omm>", headers=h), 422)
    assert p["errors"][0]["field"] == "body"
    p = problem_of(
        client.post(SC, content="x", headers={**admin, "Content-Type": "image/png"}), 415
    )
    assert "image/png" in p["detail"]
    p = problem_of(
        client.post(SC, content="{", headers={**admin, "Content-Type": "application/json"}), 422
    )
    assert p["errors"][0]["field"] == "body"
    assert table_counts(app)["spacecraft"] == 0


def test_tles_body_needs_exactly_one_kind(client: TestClient, admin) -> None:
    sc = client.post(SC, json={"name": "A", "norad_id": 25544}, headers=admin).json()
    url = f"{SC}/{sc['id']}/tles"
    p = problem_of(client.post(url, json={"tle": [L1, L2], "omm": gp_json()}, headers=admin), 422)
    assert p["errors"][0]["field"] == "tle"
    p = problem_of(client.post(url, json={"omm": json.dumps(gp_json())}, headers=admin), 422)
    assert p["errors"][0]["field"].startswith("body.omm")
