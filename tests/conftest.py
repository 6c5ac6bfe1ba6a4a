"""Shared fixtures: a migrated database per test (SQLite always; PostgreSQL when
MAGBIAS_TEST_POSTGRES_URL is set, in a fresh schema per test, dropped afterwards), the app,
a TestClient, one API key per role, and a real ``magbias serve`` process."""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import text
from sqlalchemy.engine import make_url

from app.db.migrate import upgrade_head
from app.db.session import make_engine
from app.main import create_app
from app.services.auth import ROLES, create_key
from app.settings import Settings

PG_URL = os.environ.get("MAGBIAS_TEST_POSTGRES_URL")

# a write after a read in a deferred SQLite transaction fails loudly here (app.db.session),
# in this process and in the servers and workers the tests start, instead of only under load
os.environ["MAGBIAS_SQLITE_STRICT_WRITES"] = "1"
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A migrated SQLite file, copied for each test (faster than migrating each time)."""
    path = tmp_path_factory.mktemp("template") / "template.db"
    upgrade_head(f"sqlite:///{path}")
    return path


@contextlib.contextmanager
def postgres_schema_url(base_url: str, *, migrate: bool = True) -> Iterator[str]:
    """A URL whose connections use a fresh schema (``search_path``), dropped afterwards."""
    schema = f"t_{uuid.uuid4().hex[:16]}"
    admin = make_engine(base_url)
    try:
        with admin.begin() as conn:
            conn.execute(text(f'CREATE SCHEMA "{schema}"'))
        url = (
            make_url(base_url)
            .update_query_dict({"options": f"-csearch_path={schema}"})
            .render_as_string(hide_password=False)
        )
        if migrate:
            upgrade_head(url)
        yield url
    finally:
        with admin.begin() as conn:
            conn.execute(text(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE'))
        admin.dispose()


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def db_url(request: pytest.FixtureRequest, tmp_path: Path, sqlite_template: Path) -> Iterator[str]:
    """A migrated, empty database of each backend."""
    if request.param == "sqlite":
        path = tmp_path / "magbias.db"
        shutil.copy(sqlite_template, path)
        yield f"sqlite:///{path}"
        return
    if not PG_URL:
        pytest.skip("MAGBIAS_TEST_POSTGRES_URL is not set")
    with postgres_schema_url(PG_URL) as url:
        yield url


@pytest.fixture
def settings(db_url: str) -> Settings:
    return Settings(database_url=db_url, max_upload_bytes=1_000_000, demo=False)


@pytest.fixture
def app(settings: Settings) -> FastAPI:
    return create_app(settings)


@pytest.fixture
def client(app: FastAPI) -> Iterator[TestClient]:
    with TestClient(app) as c:
        yield c


@pytest.fixture
def keys(app: FastAPI) -> dict[str, str]:
    """One API key per role: {"viewer": key, "operator": key, "admin": key}."""
    out = {}
    with app.state.sessionmaker() as s:
        for role in ROLES:
            out[role] = create_key(s, name=f"test-{role}", role=role)[1]
    return out


def bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


@pytest.fixture
def admin(keys: dict[str, str]) -> dict[str, str]:
    return bearer(keys["admin"])


@pytest.fixture
def operator(keys: dict[str, str]) -> dict[str, str]:
    return bearer(keys["operator"])


@pytest.fixture
def viewer(keys: dict[str, str]) -> dict[str, str]:
    return bearer(keys["viewer"])


def table_counts(app: FastAPI) -> dict[str, int]:
    with app.state.sessionmaker() as s:
        return {
            t: int(s.execute(text(f"SELECT count(*) FROM {t}")).scalar_one())
            for t in ("spacecraft", "tles", "passes", "pass_data")
        }


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class LiveServer:
    """A ``magbias serve`` subprocess."""

    base_url: str
    admin_key: str
    process: subprocess.Popen[bytes]
    stdout_path: Path
    stderr_path: Path

    def headers(self, key: str | None = None) -> dict[str, str]:
        return bearer(key or self.admin_key)


@contextlib.contextmanager
def live_server(database_url: str, workdir: Path, **env: str) -> Iterator[LiveServer]:
    port = free_port()
    out, err = workdir / "serve.out", workdir / "serve.err"
    environ = {
        **os.environ,
        "MAGBIAS_DATABASE_URL": database_url,
        "MAGBIAS_PORT": str(port),
        "MAGBIAS_HOST": "127.0.0.1",
        "MAGBIAS_DEMO": "false",
        **env,
    }
    with out.open("wb") as fo, err.open("wb") as fe:
        proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--no-worker", "--no-scheduler"],
            cwd=workdir,
            env=environ,
            stdout=fo,
            stderr=fe,
        )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"server exited: {err.read_text()[-3000:]}")
            try:
                if httpx.get(base + "/readyz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"server did not become ready: {err.read_text()[-3000:]}")
            time.sleep(0.1)
        key = (workdir / "magbias-admin.key").read_text().strip()
        yield LiveServer(base, key, proc, out, err)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture
def server(db_url: str, tmp_path: Path) -> Iterator[LiveServer]:
    with live_server(db_url, tmp_path) as s:
        yield s


def problem_of(resp: httpx.Response, status: int) -> dict[str, Any]:
    """Assert a problem+json answer with this status; return its body."""
    assert resp.status_code == status, resp.text
    assert resp.headers["content-type"].startswith("application/problem+json"), resp.headers
    body: dict[str, Any] = resp.json()
    assert body["status"] == status
    assert body["title"] and body["detail"] and body["type"]
    return body
