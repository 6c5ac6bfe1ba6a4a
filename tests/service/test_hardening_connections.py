"""Pooled clients against a real uvicorn server: an error answered before the body was read
says ``Connection: close``; other answers keep the connection usable. 405 names every method
of the path in ``Allow``."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import httpx
import pytest
import uvicorn
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from tests.helpers.api import problem_of
from tests.helpers.servers import free_port


@pytest.fixture
def served(settings: Settings) -> Iterator[str]:
    app = create_app(settings)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "server did not start"
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(10)


def test_pooled_client_survives_error_answers(served: str) -> None:
    big = b"time,bx,by,bz,mode\n" + b"x" * 3_000_000
    csv = {"Content-Type": "text/csv"}
    with httpx.Client(base_url=served, limits=httpx.Limits(max_connections=1)) as c:
        for _ in range(5):
            # refused before the body is read (no key; body above the upload limit)
            r = c.post("/api/v1/spacecraft/1/passes", content=big, headers=csv)
            assert r.status_code == 401 and r.headers["connection"] == "close"
            assert c.get("/healthz").status_code == 200
            r = c.post(
                "/api/v1/spacecraft/1/passes",
                content=big,
                headers={**csv, "Authorization": "Bearer mbk_x"},
            )
            assert r.status_code == 401 and r.headers["connection"] == "close"
            # an error after the whole (small) body was read keeps the connection
            r = c.post(
                "/api/v1/keys", content=b"{bad", headers={"Content-Type": "application/json"}
            )
            assert r.status_code == 401 and r.headers.get("connection") != "close"
            assert c.get("/api/v1/spacecraft").status_code == 401
            assert c.request("PUT", "/api/v1/spacecraft").status_code == 405
            assert c.get("/healthz").status_code == 200


@pytest.mark.parametrize(
    ("method", "path", "allow"),
    [
        ("PUT", "/api/v1/spacecraft", "GET, POST"),
        ("DELETE", "/api/v1/spacecraft/1", "GET, PATCH"),
        ("GET", "/api/v1/keys/1", "DELETE"),
        ("PATCH", "/api/v1/spacecraft/1/passes", "GET, POST"),
        ("POST", "/healthz", "GET"),
    ],
)
def test_405_names_every_method_of_the_path(
    client: TestClient, admin: dict[str, str], method: str, path: str, allow: str
) -> None:
    r = client.request(method, path, headers=admin)
    problem_of(r, 405)
    assert r.headers["allow"] == allow
    for m in allow.split(", "):  # and each one named is answered (not 405)
        assert client.request(m, path, headers=admin).status_code != 405
