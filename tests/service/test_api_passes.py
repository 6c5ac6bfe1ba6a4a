"""Pass upload through the HTTP API: every validation rule as problem+json naming row and
column with nothing stored, idempotent re-upload, 409 overlap, 413, 415, listing, samples."""

from __future__ import annotations

import asyncio
import hashlib
import io
import json
import zipfile
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from starlette.requests import Request

from app.api.routes.passes import read_body as _read_body
from app.errors import PayloadTooLargeError
from app.main import create_app
from app.settings import Settings
from calib_core import unix_to_iso
from tests.helpers.api import problem_of, table_counts
from tests.helpers.factories import (
    T0_UNIX,
    csv_from_rows,
    csv_rows,
    make_telemetry,
    pass_csv,
    spacecraft_payload,
    telemetry_csv,
    telemetry_json,
)

CSV = {"Content-Type": "text/csv"}
JSON = {"Content-Type": "application/json"}


@pytest.fixture
def sc(client: TestClient, admin: dict[str, str]) -> dict[str, Any]:
    r = client.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin)
    assert r.status_code == 201
    return dict(r.json())


def _url(sc: dict[str, Any]) -> str:
    return f"/api/v1/spacecraft/{sc['id']}/passes"


def test_upload_csv_then_metadata_list_and_samples(client: TestClient, sc, operator) -> None:
    tm = make_telemetry(n=30, modes=("earth", "sun"), temperature=True)
    r = client.post(_url(sc), content=telemetry_csv(tm), headers={**operator, **CSV})
    assert r.status_code == 201, r.text
    p = r.json()
    assert p["samples"] == 30
    assert p["start"] == unix_to_iso(T0_UNIX) and p["end"] == unix_to_iso(T0_UNIX + 290.0)
    assert p["start_unix"] == T0_UNIX and p["end_unix"] == T0_UNIX + 290.0
    assert p["modes"] == ["earth", "sun"]
    assert set(p["columns"]) == {"mtq", "temperature"}
    assert p["stored_bytes"] > 0 and len(p["content_hash"]) == 64
    assert client.get(f"{_url(sc)}/{p['id']}", headers=operator).json() == p
    listing = client.get(_url(sc), headers=operator)
    assert listing.headers["X-Total-Count"] == "1" and listing.json() == [p]
    # stored samples come back in the upload format; re-uploading them is idempotent
    for fmt, ctype in (("json", JSON), ("csv", CSV)):
        s = client.get(f"{_url(sc)}/{p['id']}/samples", params={"format": fmt}, headers=operator)
        assert s.status_code == 200 and s.headers["content-type"].startswith(ctype["Content-Type"])
        again = client.post(_url(sc), content=s.content, headers={**operator, **ctype})
        assert again.status_code == 200 and again.json()["id"] == p["id"], (fmt, again.text)
    doc = client.get(f"{_url(sc)}/{p['id']}/samples?format=json", headers=operator).json()
    assert np.array_equal(np.asarray(doc["bx"]), tm.b_nT[:, 0])
    assert doc["time"] == tm.time_unix.tolist()


def test_identical_reupload_returns_stored_pass(client: TestClient, app, sc, operator) -> None:
    tm = make_telemetry(n=10)
    first = client.post(_url(sc), content=telemetry_csv(tm), headers={**operator, **CSV})
    assert first.status_code == 201
    again = client.post(_url(sc), content=telemetry_csv(tm), headers={**operator, **CSV})
    assert again.status_code == 200 and again.json() == first.json()
    # the same samples as JSON (Unix-second times) are the same content
    as_json = client.post(
        _url(sc), content=telemetry_json(tm, time_format="unix"), headers={**operator, **JSON}
    )
    assert as_json.status_code == 200 and as_json.json()["id"] == first.json()["id"]
    assert table_counts(app)["passes"] == 1 and table_counts(app)["pass_data"] == 1


def test_identical_body_is_answered_before_parsing(
    client: TestClient, app, sc, admin, operator, monkeypatch: pytest.MonkeyPatch
) -> None:
    from app.services import passes as pass_svc

    tm = make_telemetry(n=40)
    body = telemetry_csv(tm)
    first = client.post(_url(sc), content=body, headers={**operator, **CSV})
    assert first.status_code == 201, first.text
    parsed: list[int] = []
    real = pass_svc.prepare_pass

    def counting(*args: Any, **kwargs: Any) -> pass_svc.PreparedPass:
        parsed.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(pass_svc, "prepare_pass", counting)
    again = client.post(_url(sc), content=body, headers={**operator, **CSV})
    assert again.status_code == 200 and again.json() == first.json()
    assert parsed == []  # recognised by the body hash
    # other bytes with the same samples go through the parser and find the content hash
    as_json = client.post(
        _url(sc), content=telemetry_json(tm, time_format="unix"), headers={**operator, **JSON}
    )
    assert as_json.status_code == 200 and as_json.json() == first.json() and parsed == [1]
    # the same bytes under a narrower sensor range are validated again, as a first upload is
    peak = float(np.max(np.linalg.norm(tm.b_nT, axis=1)))
    r = client.patch(
        f"/api/v1/spacecraft/{sc['id']}",
        json={"config": {"sensor_range_nT": peak - 1000.0}},
        headers=admin,
    )
    assert r.status_code == 200, r.text
    problem_of(client.post(_url(sc), content=body, headers={**operator, **CSV}), 422)
    assert parsed == [1, 1]
    assert table_counts(app)["passes"] == 1


def test_same_content_on_another_spacecraft_is_a_new_pass(
    client: TestClient, sc, admin, operator
) -> None:
    other = client.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin).json()
    body = pass_csv(n=5)
    a = client.post(_url(sc), content=body, headers={**operator, **CSV})
    b = client.post(_url(other), content=body, headers={**operator, **CSV})
    assert a.status_code == b.status_code == 201 and a.json()["id"] != b.json()["id"]


def test_overlap_with_different_content_is_409(client: TestClient, app, sc, operator) -> None:
    a = client.post(_url(sc), content=pass_csv(n=20), headers={**operator, **CSV}).json()
    # shifted by 5 samples: overlaps, different content
    b = pass_csv(n=20, start_unix=T0_UNIX + 50.0, seed=1)
    p = problem_of(client.post(_url(sc), content=b, headers={**operator, **CSV}), 409)
    assert p["stored_pass_id"] == a["id"] and f"pass {a['id']}" in p["detail"]
    # closed intervals: starting exactly at the stored end overlaps too
    c = pass_csv(n=3, start_unix=a["end_unix"], seed=2)
    problem_of(client.post(_url(sc), content=c, headers={**operator, **CSV}), 409)
    # same times, different values
    d = pass_csv(n=20, seed=3)
    problem_of(client.post(_url(sc), content=d, headers={**operator, **CSV}), 409)
    assert table_counts(app)["passes"] == 1
    # right after the stored pass: accepted
    e = pass_csv(n=3, start_unix=a["end_unix"] + 0.1, seed=4)
    assert client.post(_url(sc), content=e, headers={**operator, **CSV}).status_code == 201


def _check_invalid(
    client: TestClient,
    app: FastAPI,
    url: str,
    headers: dict[str, str],
    body: bytes,
    *,
    row: int | None,
    column: str | None,
    line: int | None = None,
    status: int = 422,
) -> dict[str, Any]:
    p = problem_of(client.post(url, content=body, headers=headers), status)
    err = p["errors"][0]
    assert err["row"] == row, p
    if line is not None:
        assert err["line"] == line, p
    if column is not None:
        assert err["column"] is not None and column in err["column"], p
        assert column in err["message"], p
    if row is not None:
        assert f"row {row}" in err["message"], p
    assert table_counts(app)["passes"] == 0 and table_counts(app)["pass_data"] == 0
    return p


def _rows() -> list[list[str]]:
    return csv_rows(pass_csv(n=8, quaternions=True, ephemeris=True))


def _set(rows: list[list[str]], row: int, column: str, value: str) -> list[list[str]]:
    j = rows[0].index(column)
    rows[row][j] = value
    return rows


def _drop(rows: list[list[str]], *columns: str) -> list[list[str]]:
    idx = [rows[0].index(c) for c in columns]
    return [[v for j, v in enumerate(r) if j not in idx] for r in rows]


CSV_CASES: list[tuple[str, Any, int | None, str | None]] = [
    ("missing required column", lambda r: _drop(r, "bz"), None, "bz"),
    ("missing mode", lambda r: _drop(r, "mode"), None, "mode"),
    (
        "unknown column",
        lambda r: [[*r[0], "colour"], *[[*x, "red"] for x in r[1:]]],
        None,
        "colour",
    ),
    ("unparseable time", lambda r: _set(r, 3, "time", "yesterday"), 3, "time"),
    ("unparseable number", lambda r: _set(r, 4, "by", "abc"), 4, "by"),
    ("NaN", lambda r: _set(r, 2, "bx", "nan"), 2, "bx"),
    ("infinite", lambda r: _set(r, 5, "bz", "inf"), 5, "bz"),
    ("infinite ephemeris", lambda r: _set(r, 5, "vx", "-inf"), 5, "vx"),
    ("beyond sensor range", lambda r: _set(r, 6, "bx", "150000.0"), 6, "bx"),
    ("time not increasing", lambda r: _set(r, 4, "time", r[2][0]), 4, "time"),
    ("duplicated time", lambda r: _set(r, 4, "time", r[3][0]), 4, "time"),
    ("quaternion norm", lambda r: _set(r, 7, "qw", "0.9"), 7, "q"),
    ("partial quaternion", lambda r: _drop(r, "qz"), None, "q"),
    ("partial ephemeris", lambda r: _drop(r, "vz"), None, "v"),
    ("mtq not 0/1", lambda r: _set(r, 1, "mtq", "2"), 1, "mtq"),
    ("empty cell", lambda r: _set(r, 8, "by", ""), 8, "by"),
    ("empty mode", lambda r: _set(r, 8, "mode", ""), 8, "mode"),
    ("no data rows", lambda r: r[:1], None, None),
    ("no header", lambda r: r[1:], None, None),
]


@pytest.mark.parametrize("case", CSV_CASES, ids=[c[0] for c in CSV_CASES])
def test_every_csv_rule_is_422_naming_row_and_column(
    client: TestClient, app, sc, operator, case
) -> None:
    _, edit, row, column = case
    body = csv_from_rows(edit(_rows()))
    _check_invalid(
        client,
        app,
        _url(sc),
        {**operator, **CSV},
        body,
        row=row,
        column=column,
        line=None if row is None else row + 1,
    )


def _json_doc() -> dict[str, list[Any]]:
    return dict(json.loads(telemetry_json(make_telemetry(n=8, quaternions=True))))


def _jset(column: str, i: int, value: Any) -> Any:
    def edit(d: dict[str, list[Any]]) -> dict[str, list[Any]]:
        d[column][i] = value
        return d

    return edit


JSON_CASES: list[tuple[str, Any, int | None, str | None]] = [
    ("missing column", lambda d: {k: v for k, v in d.items() if k != "bx"}, None, "bx"),
    ("unknown column", lambda d: {**d, "colour": ["red"] * 8}, None, "colour"),
    ("mismatched lengths", lambda d: {**d, "by": d["by"][:-1]}, 8, "by"),
    ("unparseable time", _jset("time", 2, "not a time"), 3, "time"),
    ("unparseable number", _jset("bz", 4, "abc"), 5, "bz"),
    ("beyond sensor range", _jset("by", 0, -2.0e5), 1, "by"),
    ("time not increasing", lambda d: {**d, "time": d["time"][::-1]}, 2, "time"),
    ("quaternion norm", _jset("qx", 3, 0.9), 4, "q"),
]


@pytest.mark.parametrize("case", JSON_CASES, ids=[c[0] for c in JSON_CASES])
def test_every_json_rule_is_422_naming_row_and_column(
    client: TestClient, app, sc, operator, case
) -> None:
    _, edit, row, column = case
    body = json.dumps(edit(_json_doc())).encode()
    _check_invalid(client, app, _url(sc), {**operator, **JSON}, body, row=row, column=column)


def test_invalid_json_document_is_422(client: TestClient, app, sc, operator) -> None:
    for body in (b"{not json", b"[1, 2, 3]"):
        p = problem_of(client.post(_url(sc), content=body, headers={**operator, **JSON}), 422)
        assert p["errors"]
    assert table_counts(app)["passes"] == 0


def test_sensor_range_comes_from_the_spacecraft_config(
    client: TestClient, app, admin, operator
) -> None:
    sc = client.post(
        "/api/v1/spacecraft",
        json=spacecraft_payload(config={"sensor_range_nT": 30000}),
        headers=admin,
    ).json()
    rows = csv_rows(pass_csv(n=5))
    rows = _set(rows, 2, "bx", "31000.0")
    _set(rows, 2, "by", "0.0")
    _set(rows, 2, "bz", "0.0")
    _check_invalid(
        client, app, _url(sc), {**operator, **CSV}, csv_from_rows(rows), row=2, column=None
    )


def test_unsupported_content_type_is_415(client: TestClient, app, sc, operator) -> None:
    body = pass_csv(n=3)
    problem_of(
        client.post(_url(sc), content=body, headers={**operator, "Content-Type": "text/xml"}), 415
    )
    problem_of(client.post(_url(sc), content=body, headers=operator), 415)
    assert table_counts(app)["passes"] == 0


@pytest.fixture
def small_limit_client(db_url: str) -> Iterator[TestClient]:
    app = create_app(Settings(database_url=db_url, max_upload_bytes=2000))
    with TestClient(app) as c:
        yield c


def test_too_large_is_413(small_limit_client: TestClient, app, keys) -> None:
    c = small_limit_client
    admin = {"Authorization": f"Bearer {keys['admin']}"}
    sc = c.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin).json()
    big = pass_csv(n=200)
    assert len(big) > 2000
    p = problem_of(c.post(_url(sc), content=big, headers={**admin, **CSV}), 413)
    assert "2000" in p["detail"]

    # no Content-Length (chunked): counted while streaming
    def chunks() -> Iterator[bytes]:
        for i in range(0, len(big), 500):
            yield big[i : i + 500]

    problem_of(c.post(_url(sc), content=chunks(), headers={**admin, **CSV}), 413)
    assert c.get(_url(sc), headers=admin).json() == []


def test_body_reading_stops_at_the_limit() -> None:
    """An endless body: reading stops at the first chunk past the limit."""
    received = []

    async def receive() -> dict[str, Any]:
        received.append(1)
        return {"type": "http.request", "body": b"x" * 500, "more_body": True}

    req = Request({"type": "http", "method": "POST", "path": "/", "headers": []}, receive)
    with pytest.raises(PayloadTooLargeError, match="2000"):
        asyncio.run(_read_body(req, 2000))
    assert len(received) == 5  # 2,500 bytes read, then no more
    big = Request(
        {"type": "http", "method": "POST", "path": "/", "headers": [(b"content-length", b"9999")]},
        receive,
    )
    received.clear()
    with pytest.raises(PayloadTooLargeError, match="9999"):
        asyncio.run(_read_body(big, 2000))
    assert received == []  # refused from Content-Length alone


def test_body_hash_is_of_every_chunk_in_order() -> None:
    """The hash fed chunk by chunk while the body arrives is the hash of the body; a body
    refused midway is refused."""
    rng = np.random.default_rng(3)
    parts = [rng.bytes(int(n)) for n in rng.integers(1, 700_000, 40)]
    sent = iter(parts)

    async def receive() -> dict[str, Any]:
        part = next(sent, None)
        return {"type": "http.request", "body": part or b"", "more_body": part is not None}

    req = Request({"type": "http", "method": "POST", "path": "/", "headers": []}, receive)
    hasher = hashlib.sha256()
    body = asyncio.run(_read_body(req, 1 << 30, hasher=hasher))
    assert body == b"".join(parts) and len(body) > 3 * (4 << 20)
    assert hasher.hexdigest() == hashlib.sha256(body).hexdigest()
    sent = iter(parts)
    req = Request({"type": "http", "method": "POST", "path": "/", "headers": []}, receive)
    with pytest.raises(PayloadTooLargeError):
        asyncio.run(_read_body(req, 9 << 20, hasher=hashlib.sha256()))


def test_upload_digest_is_blake3_of_its_key_and_the_body() -> None:
    """The body digest: BLAKE3 (independent reference: the one-shot hash of key + body), 64 hex
    digits (the column's width), different for another content type or limit."""
    import blake3

    from app.services.passes import upload_hasher

    limits = dict(
        sensor_range_nT=1e5, quaternion_tolerance=1e-3, max_samples=10, max_decoded_bytes=99
    )
    body = np.random.default_rng(5).bytes(3_000_000)
    h = upload_hasher("text/csv", **limits)
    for i in range(0, len(body), 65_536):
        h.update(body[i : i + 65_536])
    key = b"magbias-upload blake3 1\ntext/csv\n100000.0\n0.001\n10\n99\n"
    assert h.hexdigest() == blake3.blake3(key + body).hexdigest()
    assert len(h.hexdigest()) == 64
    other = upload_hasher("application/json", **limits)
    narrower = upload_hasher("text/csv", **{**limits, "sensor_range_nT": 9e4})
    for g in (other, narrower):
        g.update(body)
        assert g.hexdigest() != h.hexdigest()


def test_a_pass_stored_under_an_older_body_digest_is_found_by_content(
    client: TestClient, app, sc, operator
) -> None:
    """A pass stored with a SHA-256 body digest (before BLAKE3): the same bytes again are
    parsed, found by their content hash and answered 200 with that pass, nothing added."""
    from sqlalchemy import update

    from app.db.models import Pass

    body = telemetry_csv(make_telemetry(n=30))
    first = client.post(_url(sc), content=body, headers={**operator, **CSV})
    assert first.status_code == 201, first.text
    old = hashlib.sha256(b"magbias-upload 1\n" + body).hexdigest()
    with app.state.sessionmaker() as s:
        s.execute(update(Pass).where(Pass.id == first.json()["id"]).values(body_hash=old))
        s.commit()
    again = client.post(_url(sc), content=body, headers={**operator, **CSV})
    assert again.status_code == 200 and again.json() == first.json()
    assert table_counts(app)["passes"] == 1


def test_more_samples_than_allowed_is_413(db_url: str, keys) -> None:
    app = create_app(Settings(database_url=db_url, max_pass_samples=50))
    admin = {"Authorization": f"Bearer {keys['admin']}"}
    with TestClient(app) as c:
        sc = c.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin).json()
        assert c.post(_url(sc), content=pass_csv(n=50), headers={**admin, **CSV}).status_code == 201
        body = pass_csv(n=51, start_unix=T0_UNIX + 1e4)
        p = problem_of(c.post(_url(sc), content=body, headers={**admin, **CSV}), 413)
        assert "50" in p["detail"]
        assert c.get(_url(sc), headers=admin).headers["X-Total-Count"] == "1"


def test_listing_filters_and_pagination(client: TestClient, sc, operator) -> None:
    ids = []
    for k in range(4):  # passes of 10 samples every 1000 s
        body = pass_csv(n=10, start_unix=T0_UNIX + 1000.0 * k, seed=k)
        ids.append(client.post(_url(sc), content=body, headers={**operator, **CSV}).json()["id"])

    def listed(**params: Any) -> tuple[list[int], str]:
        r = client.get(_url(sc), params=params, headers=operator)
        assert r.status_code == 200, r.text
        return [p["id"] for p in r.json()], r.headers["X-Total-Count"]

    assert listed() == (ids, "4")
    # overlap semantics: a pass [1000, 1090] touches 'to'=1000 (closed interval)
    assert listed(**{"from": T0_UNIX + 95.0, "to": T0_UNIX + 1000.0}) == ([ids[1]], "1")
    assert listed(**{"from": unix_to_iso(T0_UNIX + 2050.0)}) == (ids[2:], "2")
    assert listed(to=unix_to_iso(T0_UNIX + 1050.0)) == (ids[:2], "2")
    assert listed(limit=2, offset=1) == (ids[1:3], "4")
    p = problem_of(client.get(_url(sc), params={"from": "soon"}, headers=operator), 422)
    assert p["errors"][0]["field"] == "query.from"
    problem_of(
        client.get(_url(sc), params={"from": T0_UNIX + 9, "to": T0_UNIX}, headers=operator), 422
    )


def test_unknown_spacecraft_or_pass_is_404(client: TestClient, sc, admin, operator) -> None:
    problem_of(
        client.post(
            "/api/v1/spacecraft/999/passes", content=pass_csv(), headers={**operator, **CSV}
        ),
        404,
    )
    problem_of(client.get("/api/v1/spacecraft/999/passes", headers=operator), 404)
    pid = client.post(_url(sc), content=pass_csv(), headers={**operator, **CSV}).json()["id"]
    other = client.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin).json()
    problem_of(client.get(f"{_url(other)}/{pid}", headers=operator), 404)
    problem_of(client.get(f"{_url(other)}/{pid}/samples", headers=operator), 404)
    problem_of(client.get(f"{_url(sc)}/{pid + 1}", headers=operator), 404)


def test_ingest_metrics_count_new_passes_only(client: TestClient, sc, operator, viewer) -> None:
    def samples() -> float:
        for line in client.get("/metrics", headers=viewer).text.splitlines():
            if line.startswith("magbias_samples_ingested_total "):
                return float(line.split()[1])
        raise AssertionError("metric missing")

    before = samples()
    body = pass_csv(n=25)
    assert client.post(_url(sc), content=body, headers={**operator, **CSV}).status_code == 201
    assert client.post(_url(sc), content=body, headers={**operator, **CSV}).status_code == 200
    assert samples() == before + 25


def test_hostile_bodies_are_4xx_problems_naming_the_place(
    client: TestClient, app, sc, operator
) -> None:
    nested = b'{"time": ' + b"[" * 100_000
    p = problem_of(client.post(_url(sc), content=nested, headers={**operator, **JSON}), 422)
    assert "nested too deeply" in p["detail"]
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("time", b"\x00" * 16)
    npz = {"Content-Type": "application/x-npz"}
    p = problem_of(client.post(_url(sc), content=buf.getvalue(), headers={**operator, **npz}), 422)
    assert p["errors"][0]["column"] == "time" and "not a .npy array" in p["detail"]
    rows = _set(csv_rows(pass_csv(n=5)), 3, "by", " 12.5")
    p = problem_of(
        client.post(_url(sc), content=csv_from_rows(rows), headers={**operator, **CSV}), 422
    )
    assert (p["errors"][0]["row"], p["errors"][0]["column"]) == (3, "by")
    assert "whitespace" in p["detail"]
    assert table_counts(app)["passes"] == 0


def test_npz_inflating_beyond_the_upload_limit_is_413(db_url: str, keys) -> None:
    app = create_app(Settings(database_url=db_url, max_upload_bytes=200_000))
    admin = {"Authorization": f"Bearer {keys['admin']}"}
    buf = io.BytesIO()
    n = 1_000_000  # 8 MB a column once inflated, about 8 kB deflated
    zeros = {c: np.zeros(n) for c in ("time", "bx", "by", "bz")}
    np.savez_compressed(buf, **zeros, mode=np.full(n, "e"))
    assert len(buf.getvalue()) < 200_000
    with TestClient(app) as c:
        sc = c.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin).json()
        headers = {**admin, "Content-Type": "application/x-npz"}
        p = problem_of(c.post(_url(sc), content=buf.getvalue(), headers=headers), 413)
        assert "200000" in p["detail"] and "decompressed" in p["detail"]
