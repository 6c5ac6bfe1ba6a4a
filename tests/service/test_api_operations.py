"""Operations: /healthz, /readyz (503 when the database is unreachable or not migrated),
/metrics, request ids, structured request logs, problem+json for routing errors, OpenAPI docs."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.logging_setup import JsonFormatter
from app.main import create_app
from app.settings import Settings
from tests.helpers import PG_URL
from tests.helpers.api import problem_of
from tests.helpers.factories import spacecraft_payload
from tests.helpers.servers import free_port


@pytest.mark.parametrize("prefix", ["", "/api/v1"])
def test_health_and_ready(client: TestClient, prefix: str) -> None:
    assert client.get(prefix + "/healthz").json() == {"status": "ok"}
    r = client.get(prefix + "/readyz")
    assert r.status_code == 200 and r.json()["status"] == "ready"


def _unreachable_urls(tmp_path: Path) -> list[str]:
    urls = [f"sqlite:///{tmp_path / 'no-such-dir' / 'x.db'}"]
    # a closed port: nothing listens there
    urls.append(f"postgresql+psycopg://postgres@127.0.0.1:{free_port()}/magbias")
    return urls


def test_readyz_503_when_database_unreachable(tmp_path: Path) -> None:
    for url in _unreachable_urls(tmp_path):
        app = create_app(Settings(database_url=url))
        with TestClient(app) as c:
            assert c.get("/healthz").status_code == 200  # alive, but not ready
            p = problem_of(c.get("/readyz"), 503)
            assert "database unreachable" in p["detail"], p
            problem_of(c.get("/api/v1/readyz"), 503)


def test_readyz_503_when_not_migrated(tmp_path: Path) -> None:
    app = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'empty.db'}"))
    with TestClient(app) as c:
        p = problem_of(c.get("/readyz"), 503)
        assert "magbias migrate" in p["detail"]


@pytest.mark.skipif(not PG_URL, reason="MAGBIAS_TEST_POSTGRES_URL is not set")
def test_readyz_503_when_postgres_database_missing() -> None:
    from sqlalchemy.engine import make_url

    assert PG_URL is not None
    url = make_url(PG_URL).set(database="magbias_no_such_db").render_as_string(False)
    with TestClient(create_app(Settings(database_url=url))) as c:
        problem_of(c.get("/readyz"), 503)


def _metric(text: str, name: str, **labels: str) -> float:
    want = ",".join(f'{k}="{v}"' for k, v in sorted(labels.items()))
    for line in text.splitlines():
        if line.startswith("#"):
            continue
        key, _, value = line.rpartition(" ")
        if "{" in key:
            n, _, rest = key.partition("{")
            got = ",".join(sorted(rest.rstrip("}").split(",")))
        else:
            n, got = key, ""
        if n == name and got == want:
            return float(value)
    return 0.0


def test_metrics_count_requests_by_route_template(client: TestClient, admin, viewer) -> None:
    sc = client.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin).json()
    route = "/api/v1/spacecraft/{spacecraft_id}"
    before = _metric(
        client.get("/metrics", headers=viewer).text,
        "magbias_http_requests_total",
        method="GET",
        route=route,
        status="200",
    )
    for _ in range(3):
        assert client.get(f"/api/v1/spacecraft/{sc['id']}", headers=viewer).status_code == 200
    client.get("/api/v1/spacecraft/99999", headers=viewer)
    r = client.get("/metrics", headers=viewer)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    text = r.text
    labels = {"method": "GET", "route": route}
    assert _metric(text, "magbias_http_requests_total", **labels, status="200") == before + 3
    assert _metric(text, "magbias_http_requests_total", **labels, status="404") >= 1
    assert (
        _metric(text, "magbias_http_request_duration_seconds_count", **labels, status="200")
        == before + 3
    )
    assert "magbias_samples_ingested_total" in text and "magbias_passes_ingested_total" in text
    assert str(sc["id"]) + "}" not in text  # raw paths never become labels


def test_request_id_echoed_or_generated(client: TestClient) -> None:
    r = client.get("/healthz", headers={"X-Request-ID": "abc-123"})
    assert r.headers["x-request-id"] == "abc-123"
    generated = client.get("/healthz").headers["x-request-id"]
    assert len(generated) == 32
    bad = "bad id; <script>"
    replaced = client.get("/healthz", headers={"X-Request-ID": bad}).headers["x-request-id"]
    assert replaced != bad and len(replaced) == 32


def test_structured_request_log(
    client: TestClient, viewer, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.INFO, logger="magbias.access"):
        client.get("/api/v1/spacecraft/777", headers={**viewer, "X-Request-ID": "rid-1"})
    recs = [r for r in caplog.records if r.name == "magbias.access"]
    assert recs, "no request log"
    line: dict[str, Any] = json.loads(JsonFormatter().format(recs[-1]))
    assert line["method"] == "GET"
    assert line["route"] == "/api/v1/spacecraft/{spacecraft_id}"
    assert line["status"] == 404
    assert line["request_id"] == "rid-1"
    assert line["key"] == "test-viewer"
    assert isinstance(line["duration_ms"], float) and line["duration_ms"] >= 0


def test_routing_errors_are_problem_json(client: TestClient, admin) -> None:
    problem_of(client.delete("/api/v1/spacecraft", headers=admin), 405)
    problem_of(client.get("/nope"), 404)


def test_openapi_has_examples_on_every_endpoint(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    schemas = spec["components"]["schemas"]

    def has_example(content: dict[str, Any]) -> bool:
        for media in content.values():
            if "example" in media or "examples" in media:
                return True
            sch = media.get("schema", {})
            sch = sch.get("items", sch)
            ref = sch.get("$ref", "")
            if ref and "examples" in schemas[ref.rsplit("/", 1)[-1]]:
                return True
        return False

    n = 0
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            n += 1
            ok = [r for c, r in op["responses"].items() if c.startswith("2")]
            assert ok and all(has_example(r.get("content", {})) for r in ok), (method, path)
            if "requestBody" in op:
                assert has_example(op["requestBody"]["content"]), (method, path)
    assert n >= 12
    assert "ApiKey" in spec["components"]["securitySchemes"]


def test_background_hook_started_and_stopped(
    settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sys
    import types

    calls: list[Any] = []
    fake = types.ModuleType("app.jobs.runtime")

    def start_background(s: Settings, worker: bool, scheduler: bool) -> Any:
        calls.append(("start", s is settings, worker, scheduler))
        return lambda: calls.append(("stop",))

    fake.start_background = start_background  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "app.jobs.runtime", fake)
    monkeypatch.setattr("app.main.importlib.util.find_spec", lambda name: object())
    with TestClient(create_app(settings, worker=True, scheduler=False)) as c:
        assert c.get("/healthz").status_code == 200
        assert calls == [("start", True, True, False)]
    assert calls[-1] == ("stop",)


def test_missing_background_module_logs_one_warning(
    settings: Settings, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr("app.main.importlib.util.find_spec", lambda name: None)
    app = create_app(settings, worker=True, scheduler=True)
    with caplog.at_level(logging.WARNING, logger="magbias"), TestClient(app) as c:
        assert c.get("/healthz").status_code == 200
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "background jobs" in warnings[0].getMessage()


def test_unexpected_error_is_problem_json_500(settings: Settings) -> None:
    app = create_app(settings)

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("kaput")

    with TestClient(app, raise_server_exceptions=False) as c:
        p = problem_of(c.get("/boom"), 500)
        assert "kaput" not in p["detail"]  # internals are not leaked
