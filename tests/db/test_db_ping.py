"""PostgreSQL pool: a connection idle longer than ``MAGBIAS_DB_PING_IDLE_S`` is pinged before
use and replaced when the server dropped it; a recently returned one is used without a ping."""

from __future__ import annotations

import time
from typing import Any

import pytest
from sqlalchemy import Engine, text

from app.db.session import engine_for, make_engine
from app.settings import Settings
from tests.helpers import PG_URL

pytestmark = [
    pytest.mark.postgres,
    pytest.mark.skipif(PG_URL is None, reason="MAGBIAS_TEST_POSTGRES_URL is not set"),
]


def _counting_pings(engine: Engine, monkeypatch: pytest.MonkeyPatch) -> list[int]:
    pings: list[int] = []
    real = engine.dialect.do_ping

    def counted(dbapi_conn: Any) -> bool:
        pings.append(1)
        return bool(real(dbapi_conn))

    monkeypatch.setattr(engine.dialect, "do_ping", counted)
    return pings


def _backend_pid(engine: Engine) -> int:
    with engine.connect() as conn:
        return int(conn.execute(text("SELECT pg_backend_pid()")).scalar_one())


def test_recently_returned_connection_is_not_pinged(monkeypatch: pytest.MonkeyPatch) -> None:
    assert PG_URL is not None
    engine = make_engine(PG_URL, ping_idle_s=30.0, pool_size=1, max_overflow=0)
    pings = _counting_pings(engine, monkeypatch)
    try:
        pids = {_backend_pid(engine) for _ in range(5)}
        assert len(pids) == 1  # the same pooled connection each time
        assert pings == []
    finally:
        engine.dispose()


def test_idle_connection_is_pinged_and_a_dropped_one_replaced(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    assert PG_URL is not None
    engine = make_engine(PG_URL, ping_idle_s=0.05, pool_size=1, max_overflow=0)
    admin = make_engine(PG_URL)
    pings = _counting_pings(engine, monkeypatch)
    try:
        first = _backend_pid(engine)
        time.sleep(0.1)
        assert _backend_pid(engine) == first  # idle: pinged, alive, kept
        assert len(pings) == 1
        with admin.connect() as conn:  # the server drops the pooled connection
            assert conn.execute(text("SELECT pg_terminate_backend(:p)"), {"p": first}).scalar()
        time.sleep(0.1)
        second = _backend_pid(engine)  # no error: the ping found it dead, a new one served
        assert second != first
        assert len(pings) == 2
    finally:
        engine.dispose()
        admin.dispose()


def test_zero_pings_at_every_checkout(monkeypatch: pytest.MonkeyPatch) -> None:
    assert PG_URL is not None
    engine = engine_for(Settings(database_url=PG_URL, db_ping_idle_s=0.0))
    pings = _counting_pings(engine, monkeypatch)
    try:
        for _ in range(3):
            _backend_pid(engine)
        assert len(pings) == 3
    finally:
        engine.dispose()
