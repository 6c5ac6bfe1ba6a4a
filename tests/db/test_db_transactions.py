"""SQLite transactions that write start as writers (``BEGIN IMMEDIATE``).

In WAL mode a deferred transaction that has read and then writes fails at once with "database
is locked" when another connection committed in between (its snapshot is stale; the busy
timeout does not help). These tests show that failure on a bare connection, that
``write_session`` and the request sessions of mutating HTTP methods avoid it, and that the
strict guard the test suite runs with catches a read-then-write in a deferred transaction.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Connection, Engine, event, insert, select, text, update
from sqlalchemy.exc import OperationalError

from app.db.migrate import upgrade_head
from app.db.models import ApiKey, Spacecraft
from app.db.session import DeferredWriteError, make_engine, make_sessionmaker, write_session
from app.main import create_app
from app.services.auth import create_key
from app.settings import Settings
from tests.helpers.factories import spacecraft_payload


@pytest.fixture()
def engine(tmp_path: Path) -> Iterator[Engine]:
    url = f"sqlite:///{tmp_path / 'tx.db'}"
    upgrade_head(url)
    eng = make_engine(url)
    yield eng
    eng.dispose()


def _other_writer_commits(eng: Engine) -> None:
    with eng.connect() as other:
        other.execute(insert(ApiKey).values(name="o", role="viewer", prefix="p", key_sha256="h"))
        other.commit()


def test_stale_snapshot_write_fails_in_a_deferred_transaction(tmp_path: Path) -> None:
    """The failure mode itself (guard off): read, another connection commits, write."""
    url = f"sqlite:///{tmp_path / 'tx.db'}"
    upgrade_head(url)
    engine = make_engine(url, strict_writes=False)
    with engine.connect() as conn:
        conn.execute(select(ApiKey.id)).all()  # the snapshot is taken here
        _other_writer_commits(engine)
        with pytest.raises(OperationalError, match="database is locked"):
            conn.execute(insert(ApiKey).values(name="a", role="viewer", prefix="q", key_sha256="g"))
    engine.dispose()


def test_write_session_holds_the_lock_from_the_first_read(engine: Engine) -> None:
    """The other writer waits for the write session instead of invalidating its snapshot."""
    factory = make_sessionmaker(engine)
    other_done = threading.Event()
    with write_session(factory) as s:
        s.execute(select(ApiKey.id)).all()
        t = threading.Thread(target=lambda: (_other_writer_commits(engine), other_done.set()))
        t.start()
        assert not other_done.wait(0.3)  # blocked behind our write lock
        create_key(s, name="mine", role="viewer")  # commits
        # a second transaction of the same session is a writer too
        s.execute(select(ApiKey.id)).all()
        s.execute(update(ApiKey).where(ApiKey.name == "mine").values(role="admin"))
        s.commit()
    t.join(10)
    assert other_done.is_set()
    with factory() as s:
        roles = {n: r for n, r in s.execute(select(ApiKey.name, ApiKey.role)).all()}
    assert roles == {"mine": "admin", "o": "viewer"}


def test_guard_rejects_a_read_then_write_in_a_deferred_transaction(engine: Engine) -> None:
    assert Settings().sqlite_strict_writes  # set by tests/conftest.py for the whole suite
    factory = make_sessionmaker(engine)
    with factory() as s:
        s.execute(select(ApiKey.id)).all()
        with pytest.raises(DeferredWriteError, match="write_session"):
            create_key(s, name="late", role="viewer")
    with factory() as s:  # a write first (no snapshot to go stale) is fine
        create_key(s, name="first", role="viewer")
    with engine.connect() as conn:  # so is a read-only transaction
        assert conn.execute(text("SELECT count(*) FROM api_keys")).scalar_one() == 1


def test_mutating_requests_get_writer_sessions(tmp_path: Path) -> None:
    """Every POST/PATCH/DELETE route that reads before writing runs in a writer session (under
    the guard a deferred one would answer 500)."""
    url = f"sqlite:///{tmp_path / 'api.db'}"
    upgrade_head(url)
    settings = Settings(database_url=url, demo=False)
    app = create_app(settings, worker=False, scheduler=False)
    writes: list[tuple[bool, str]] = []  # (in a writer transaction, statement)
    reads: list[bool] = []
    engine = app.state.sessionmaker.kw["bind"]

    @event.listens_for(engine, "before_cursor_execute")
    def _record(conn: Connection, _cur: object, statement: str, *_a: object) -> None:
        writer = bool(conn.get_execution_options().get("magbias_sqlite_immediate"))
        verb = statement.lstrip().split(None, 1)[0].upper()
        if verb in ("INSERT", "UPDATE", "DELETE"):
            writes.append((writer, statement[:40]))
        elif verb == "SELECT":
            reads.append(writer)

    with TestClient(app, raise_server_exceptions=False) as c:
        with write_session(app.state.sessionmaker) as s:
            h = {"Authorization": f"Bearer {create_key(s, name='adm', role='admin')[1]}"}
        r = c.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=h)
        assert r.status_code == 201, r.text
        sc = r.json()["id"]
        calls = [
            ("PATCH", f"/api/v1/spacecraft/{sc}", {"name": "RENAMED-1"}),
            ("POST", "/api/v1/keys", {"name": "viewer-1", "role": "viewer"}),
            ("POST", f"/api/v1/spacecraft/{sc}/estimations", {}),
        ]
        key_id = None
        for method, path, body in calls:
            writes.clear()
            r = c.request(method, path, json=body, headers=h)
            assert r.status_code in (200, 201, 202), (method, path, r.status_code, r.text)
            assert writes and all(w for w, _ in writes), (method, path, writes)
            key_id = r.json().get("id", key_id)
        writes.clear()
        r = c.delete(f"/api/v1/keys/{key_id}", headers=h)
        assert r.status_code == 200, r.text
        assert writes and all(w for w, _ in writes), writes
        reads.clear()
        assert c.get(f"/api/v1/spacecraft/{sc}", headers=h).status_code == 200
        assert reads and not any(reads)  # reads stay deferred: they never block writers
    with make_sessionmaker(engine)() as s:
        assert s.execute(select(Spacecraft.name)).scalar_one() == "RENAMED-1"
