"""A database outage answers 503 problem+json with Retry-After (never 500), and the service
recovers by itself when the database is back."""

from __future__ import annotations

import contextlib
import socket
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event
from sqlalchemy import exc as sa_exc
from sqlalchemy.engine import make_url

from app.main import create_app
from app.services.auth import create_key
from app.settings import Settings
from tests.helpers import PG_URL
from tests.helpers.api import bearer, problem_of
from tests.helpers.databases import postgres_schema_url
from tests.helpers.servers import free_port


def _assert_outage(resp: Any) -> None:
    body = problem_of(resp, 503)
    assert body["type"] == "urn:magbias:problem:unavailable"
    assert int(resp.headers["Retry-After"]) > 0


def test_unreachable_postgres_is_503_with_retry_after() -> None:
    url = f"postgresql+psycopg://postgres@127.0.0.1:{free_port()}/magbias"
    app = create_app(Settings(database_url=url, demo=False))
    with TestClient(app) as client:
        key = bearer("mbk_" + "x" * 43)
        _assert_outage(client.get("/api/v1/spacecraft", headers=key))
        _assert_outage(client.post("/api/v1/spacecraft", json={}, headers=key))
        _assert_outage(client.get("/readyz"))
        assert client.get("/healthz").status_code == 200


def test_outage_and_recovery_without_restart(client: TestClient, app: Any, admin: Any) -> None:
    """The engine fails every statement while the database is 'down' (as a driver does when
    the server is gone); requests answer 503, and the same app serves again afterwards."""
    down = threading.Event()

    @event.listens_for(app.state.engine, "before_cursor_execute")
    def _fail(*_args: Any) -> None:
        if down.is_set():
            raise sa_exc.OperationalError("SELECT 1", {}, ConnectionError("server closed"))

    assert client.get("/api/v1/spacecraft", headers=admin).status_code == 200
    down.set()
    _assert_outage(client.get("/api/v1/spacecraft", headers=admin))
    _assert_outage(client.post("/api/v1/keys", json={"name": "n", "role": "viewer"}, headers=admin))
    _assert_outage(client.get("/readyz"))
    down.clear()
    assert client.get("/api/v1/spacecraft", headers=admin).status_code == 200
    assert client.get("/readyz").status_code == 200


class _Proxy:
    """A TCP forwarder to PostgreSQL that can be taken down (listener and every connection
    closed) and brought back on the same port."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.port = free_port()
        self._conns: list[socket.socket] = []
        self._listener: socket.socket | None = None
        self._lock = threading.Lock()

    def up(self) -> None:
        ls = socket.socket()
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        ls.bind(("127.0.0.1", self.port))
        ls.listen(16)
        self._listener = ls
        threading.Thread(target=self._accept, args=(ls,), daemon=True).start()

    def down(self) -> None:
        with self._lock:
            if self._listener is not None:
                with contextlib.suppress(OSError):  # wakes the thread blocked in accept()
                    self._listener.shutdown(socket.SHUT_RDWR)
                self._listener.close()
                self._listener = None
            for c in self._conns:
                with contextlib.suppress(OSError):
                    c.shutdown(socket.SHUT_RDWR)
                c.close()
            self._conns.clear()

    def _accept(self, ls: socket.socket) -> None:
        while True:
            try:
                client, _ = ls.accept()
            except OSError:
                return
            server = socket.create_connection(self.target)
            with self._lock:
                self._conns += [client, server]
            for a, b in ((client, server), (server, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    @staticmethod
    def _pipe(src: socket.socket, dst: socket.socket) -> None:
        with contextlib.suppress(OSError):
            while data := src.recv(65536):
                dst.sendall(data)
        with contextlib.suppress(OSError):
            dst.shutdown(socket.SHUT_WR)


@pytest.fixture
def pg_behind_proxy() -> Iterator[tuple[str, _Proxy]]:
    if not PG_URL:
        pytest.skip("MAGBIAS_TEST_POSTGRES_URL is not set")
    with postgres_schema_url(PG_URL) as url:
        u = make_url(url)
        proxy = _Proxy((u.host or "127.0.0.1", u.port or 5432))
        proxy.up()
        try:
            yield u.set(host="127.0.0.1", port=proxy.port).render_as_string(False), proxy
        finally:
            proxy.down()


@pytest.mark.postgres
def test_postgres_going_away_is_503_then_recovers(
    pg_behind_proxy: tuple[str, _Proxy], tmp_path: Path
) -> None:
    url, proxy = pg_behind_proxy
    app = create_app(Settings(database_url=url, demo=False))
    with app.state.sessionmaker() as s:
        key = bearer(create_key(s, name="admin", role="admin")[1])
    with TestClient(app) as client:
        assert client.get("/api/v1/spacecraft", headers=key).status_code == 200
        proxy.down()
        _assert_outage(client.get("/api/v1/spacecraft", headers=key))
        _assert_outage(client.get("/readyz"))
        proxy.up()
        assert client.get("/api/v1/spacecraft", headers=key).status_code == 200
        assert client.get("/readyz").status_code == 200
