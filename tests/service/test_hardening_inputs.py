"""Every input gets a 4xx naming the field: ids beyond 64 bits, times outside the one accepted
range, control characters in names and mode labels; ids are 64-bit on every database."""

from __future__ import annotations

import json
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from sqlalchemy import text

from app.db.models import Spacecraft
from app.ui.oploop import router as oploop_router
from app.ui.routes import router as ui_router
from calib_core import timeutil
from tests.helpers.api import problem_of
from tests.helpers.factories import make_telemetry, pass_csv, spacecraft_payload, telemetry_json
from tests.service.test_ui_pages import login

API = "/api/v1"
TOO_BIG = 2**63  # one past the largest 64-bit id
BEYOND_INT32 = 2**31


def _fields(body: dict[str, Any]) -> list[str]:
    return [str(e.get("field") or e.get("column")) for e in body.get("errors", [])]


@pytest.fixture
def sc(client: TestClient, admin: dict[str, str]) -> dict[str, Any]:
    r = client.post(f"{API}/spacecraft", json=spacecraft_payload(), headers=admin)
    assert r.status_code == 201, r.text
    return dict(r.json())


@pytest.mark.parametrize(
    ("method", "url", "field"),
    [
        ("GET", f"{API}/spacecraft/{TOO_BIG}", "path.spacecraft_id"),
        ("GET", f"{API}/spacecraft/0", "path.spacecraft_id"),
        ("GET", f"{API}/spacecraft?offset={TOO_BIG}", "query.offset"),
        ("GET", f"{API}/jobs?spacecraft_id={TOO_BIG}", "query.spacecraft_id"),
        ("GET", f"{API}/jobs/{TOO_BIG}", "path.job_id"),
        ("DELETE", f"{API}/keys/{TOO_BIG}", "path.key_id"),
        ("GET", f"{API}/spacecraft/1/passes/{TOO_BIG}", "path.pass_id"),
    ],
)
def test_ids_beyond_64_bits_are_422_naming_the_field(
    client: TestClient, admin: dict[str, str], method: str, url: str, field: str
) -> None:
    body = problem_of(client.request(method, url, headers=admin), 422)
    assert field in _fields(body)


@pytest.mark.parametrize(
    ("method", "url"),
    [
        ("GET", f"{API}/spacecraft/{BEYOND_INT32}"),
        ("GET", f"{API}/spacecraft/{TOO_BIG - 1}"),
        ("GET", f"{API}/spacecraft/{BEYOND_INT32}/bias/current"),
        ("GET", f"{API}/jobs/{BEYOND_INT32}"),
        ("DELETE", f"{API}/keys/{BEYOND_INT32}"),
    ],
)
def test_ids_beyond_the_stored_range_are_404(
    client: TestClient, admin: dict[str, str], method: str, url: str
) -> None:
    problem_of(client.request(method, url, headers=admin), 404)


def test_largest_offset_and_filter_answer_empty_pages(
    client: TestClient, admin: dict[str, str], sc: dict[str, Any]
) -> None:
    r = client.get(f"{API}/spacecraft", params={"offset": TOO_BIG - 1}, headers=admin)
    assert r.status_code == 200 and r.json() == [] and r.headers["X-Total-Count"] == "1"
    r = client.get(f"{API}/jobs", params={"spacecraft_id": BEYOND_INT32}, headers=admin)
    assert r.status_code == 200 and r.json() == []


def _id_routes(app: FastAPI) -> list[tuple[str, str, list[str]]]:
    """(method, path template, id parameters) of every operation of the OpenAPI document and
    every dashboard route with an id in its path."""
    out = []
    for path, ops in app.openapi()["paths"].items():
        for method, op in ops.items():
            ids = [
                p["name"]
                for p in op.get("parameters", [])
                if p["in"] == "path" and p["name"].endswith("_id")
            ]
            out += [(method.upper(), path, ids)] if ids else []
    for route in [*ui_router.routes, *oploop_router.routes]:
        if isinstance(route, APIRoute):
            ids = [p.name for p in route.dependant.path_params if p.name.endswith("_id")]
            out += [(m, route.path, ids) for m in sorted(route.methods) if ids]
    return out


def test_every_path_id_beyond_64_bits_is_422_naming_it(
    app: FastAPI, client: TestClient, admin: dict[str, str], keys: dict[str, str]
) -> None:
    """Every route, API and dashboard (signed in), answers a path id past 64 bits with 422
    naming that parameter (an unbounded one reached the database: 500 on SQLite)."""
    routes = _id_routes(app)
    assert any(p.endswith("/series") for _, p, _ in routes)  # the list is not empty
    assert login(client, keys["admin"]).status_code == 303
    for method, template, ids in routes:
        for name in ids:
            url = template
            for other in ids:
                url = url.replace("{" + other + "}", str(TOO_BIG if other == name else 1))
            body = None if method in ("GET", "DELETE") else {}
            r = client.request(method, url, headers=admin, json=body)
            assert r.status_code == 422, (method, url, r.status_code, r.text[:200])
            if r.headers["content-type"].startswith("application/problem+json"):
                assert f"path.{name}" in _fields(r.json()), (method, url, r.text[:300])


def test_ids_are_64_bit_in_the_database(
    app: FastAPI, client: TestClient, admin: dict[str, str]
) -> None:
    big = 2**40 + 7
    with app.state.sessionmaker() as s:
        s.add(Spacecraft(id=big, name="BIG", norad_id=1, config={}))
        s.commit()
    r = client.get(f"{API}/spacecraft/{big}", headers=admin)
    assert r.status_code == 200 and r.json()["id"] == big


def test_dashboard_ids_beyond_64_bits_are_4xx(
    client: TestClient, keys: dict[str, str], sc: dict[str, Any]
) -> None:
    assert login(client, keys["viewer"]).status_code == 303
    r = client.get(f"/ui/spacecraft/{TOO_BIG}")
    assert r.status_code == 422, r.text
    r = client.get(f"/ui/spacecraft/{sc['id']}", params={"job": TOO_BIG})
    assert r.status_code == 422, r.text
    assert client.get(f"/ui/spacecraft/{BEYOND_INT32}").status_code == 404


@pytest.mark.parametrize("value", ["", "1e12", "-1e140", " 1773964800", "1_0", "nan", "true"])
@pytest.mark.parametrize("path", ["corrected", "bias/history", "passes"])
def test_query_times_outside_the_rule_are_422_naming_the_field(
    client: TestClient, viewer: dict[str, str], sc: dict[str, Any], path: str, value: str
) -> None:
    url = f"{API}/spacecraft/{sc['id']}/{path}"
    r = client.get(url, params={"from": value, "format": "json"}, headers=viewer)
    assert "query.from" in _fields(problem_of(r, 422))
    r = client.get(url, params={"to": value, "format": "json"}, headers=viewer)
    assert "query.to" in _fields(problem_of(r, 422))


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"to": 1e20}, "body.to"),
        ({"from": -1e140}, "body.from"),
        ({"from": "1e12"}, "body.from"),
        ({"to": True}, "body.to"),
        ({"from": ""}, "body.from"),
        ({"to": "2200-01-01T00:00:00Z"}, "body.to"),
    ],
)
def test_body_times_outside_the_rule_are_422_naming_the_field(
    client: TestClient, operator: dict[str, str], sc: dict[str, Any], body: Any, field: str
) -> None:
    r = client.post(f"{API}/spacecraft/{sc['id']}/estimations", json=body, headers=operator)
    assert any(f.startswith(field) for f in _fields(problem_of(r, 422))), r.text


def test_one_time_rule_accepts_both_forms_within_the_range(
    client: TestClient, operator: dict[str, str], sc: dict[str, Any]
) -> None:
    assert timeutil.parse_time("2026-03-20T00:00:00Z") == 1773964800.0
    assert timeutil.parse_time("1773964800") == timeutil.parse_time(1773964800) == 1773964800.0
    assert timeutil.parse_time(timeutil.TIME_MIN_UNIX_S) == timeutil.TIME_MIN_UNIX_S
    with pytest.raises(ValueError, match="range"):
        timeutil.parse_time(timeutil.TIME_MAX_UNIX_S)
    with pytest.raises(ValueError, match="finite"):
        timeutil.parse_time(10**400)
    body = {"from": "2026-03-20T00:00:00Z", "to": 1773964800.0 + 86400.0}
    r = client.post(f"{API}/spacecraft/{sc['id']}/estimations", json=body, headers=operator)
    assert r.status_code == 202, r.text


@pytest.mark.parametrize("name", ["a\x00b", "tab\there", "line\n", " padded", "del\x7f"])
def test_control_characters_in_names_are_422(
    client: TestClient, admin: dict[str, str], sc: dict[str, Any], name: str
) -> None:
    r = client.post(f"{API}/spacecraft", json=spacecraft_payload(name=name), headers=admin)
    assert "body.name" in _fields(problem_of(r, 422))
    r = client.patch(f"{API}/spacecraft/{sc['id']}", json={"name": name}, headers=admin)
    assert "body.name" in _fields(problem_of(r, 422))
    r = client.post(f"{API}/keys", json={"name": name, "role": "viewer"}, headers=admin)
    assert "body.name" in _fields(problem_of(r, 422))


def test_unicode_names_without_control_characters_are_kept(
    client: TestClient, admin: dict[str, str]
) -> None:
    r = client.post(f"{API}/spacecraft", json=spacecraft_payload(name="Ñu sat 7"), headers=admin)
    assert r.status_code == 201 and r.json()["name"] == "Ñu sat 7"


@pytest.mark.parametrize("label", ["ea\x00rth", "a\tb", "x" * 65, "bell\x07"])
def test_bad_mode_labels_are_422_naming_row_and_column(
    client: TestClient, operator: dict[str, str], sc: dict[str, Any], label: str
) -> None:
    doc = json.loads(telemetry_json(make_telemetry(n=20)))
    doc["mode"][5] = label
    r = client.post(
        f"{API}/spacecraft/{sc['id']}/passes",
        content=json.dumps(doc).encode(),
        headers={**operator, "Content-Type": "application/json"},
    )
    body = problem_of(r, 422)
    assert body["errors"][0]["column"] == "mode" and body["errors"][0]["row"] == 6, body


def test_service_rule_names_the_first_bad_row() -> None:
    from app.errors import PassInvalidError
    from app.services.passes import check_mode_labels

    tm = make_telemetry(n=10)
    tm.mode[3] = "ok label"
    check_mode_labels(tm)
    mode = tm.mode.astype("<U8")
    mode[7], mode[4] = "b\x00", "a\x01"
    tm.mode = mode
    with pytest.raises(PassInvalidError) as err:
        check_mode_labels(tm)
    assert err.value.extra["errors"][0]["row"] == 5
    mode[1], mode[8] = "b\x02", "a\x01"  # labels seen again later: still the first row
    with pytest.raises(PassInvalidError) as err:
        check_mode_labels(tm)
    assert err.value.extra["errors"][0]["row"] == 2
    mode[1], mode[7] = "ok", "ok"  # one bad label, in rows 5 and 9
    with pytest.raises(PassInvalidError) as err:
        check_mode_labels(tm)
    assert err.value.extra["errors"][0]["row"] == 5


def test_text_the_database_or_the_csv_reader_cannot_take_is_422(
    app: FastAPI, client: TestClient, admin: dict[str, str], sc: dict[str, Any]
) -> None:
    """Inputs the fuzzer found answering 500: a NUL in a key's spacecraft name (PostgreSQL
    text cannot hold it), a carriage return inside a CSV line of an index or pass upload."""
    body = {"name": "scoped", "role": "viewer", "spacecraft": [sc["name"], "A\x00B"]}
    p = problem_of(client.post(f"{API}/keys", json=body, headers=admin), 422)
    assert "body.spacecraft[1]" in _fields(p)
    csv_hdr = {**admin, "Content-Type": "text/csv"}
    index = b"time,value\n2026-03-20T00:00:00Z\r,-3\n"
    p = problem_of(client.put(f"{API}/indices/dst", content=index, headers=csv_hdr), 422)
    assert p["errors"][0]["field"] == "row" and p["errors"][0]["row"] == 2, p
    upload = pass_csv(n=5).replace(b"time", b"ti\rme", 1)
    url = f"{API}/spacecraft/{sc['id']}/passes"
    p = problem_of(client.post(url, content=upload, headers=csv_hdr), 422)
    assert p["errors"][0]["line"] == 1, p
    with app.state.sessionmaker() as s:
        n = s.execute(text("SELECT count(*) FROM api_keys WHERE name = 'scoped'")).scalar_one()
        stored = s.execute(text("SELECT count(*) FROM geomagnetic_indices")).scalar_one()
        assert (n, stored) == (0, 0)
