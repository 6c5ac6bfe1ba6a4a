"""Shared fixtures: a migrated database per test (SQLite always; PostgreSQL when
MAGBIAS_TEST_POSTGRES_URL is set, in a fresh schema per test, dropped afterwards), the app,
a TestClient, one API key per role, and a real ``magbias serve`` process."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from app.db.migrate import upgrade_head
from app.db.session import make_engine, make_sessionmaker
from app.main import create_app
from app.services.auth import ROLES, create_key
from app.settings import Settings
from tests.helpers import PG_URL
from tests.helpers.api import bearer
from tests.helpers.databases import postgres_schema_url
from tests.helpers.servers import LiveServer, live_server

# a write after a read in a deferred SQLite transaction fails loudly here (app.db.session),
# in this process and in the servers and workers the tests start, instead of only under load
os.environ["MAGBIAS_SQLITE_STRICT_WRITES"] = "1"


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A migrated SQLite file, copied for each test (faster than migrating each time)."""
    path = tmp_path_factory.mktemp("template") / "template.db"
    upgrade_head(f"sqlite:///{path}")
    return path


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


@pytest.fixture
def admin(keys: dict[str, str]) -> dict[str, str]:
    return bearer(keys["admin"])


@pytest.fixture
def operator(keys: dict[str, str]) -> dict[str, str]:
    return bearer(keys["operator"])


@pytest.fixture
def viewer(keys: dict[str, str]) -> dict[str, str]:
    return bearer(keys["viewer"])


@pytest.fixture
def server(db_url: str, tmp_path: Path) -> Iterator[LiveServer]:
    with live_server(db_url, tmp_path) as s:
        yield s


@pytest.fixture
def sessions(db_url: str) -> Iterator[sessionmaker[Session]]:
    """A sessionmaker on the test database (engine disposed afterwards)."""
    engine = make_engine(db_url)
    try:
        yield make_sessionmaker(engine)
    finally:
        engine.dispose()
