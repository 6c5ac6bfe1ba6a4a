"""Settings fail fast on values that cannot work together, and carry the test-suite switches."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError
from sqlalchemy import select

from app.db.migrate import upgrade_head
from app.db.models import ApiKey
from app.db.session import DeferredWriteError, engine_for, make_sessionmaker
from app.services.auth import create_key
from app.settings import Settings


def test_defaults_are_consistent() -> None:
    s = Settings()
    assert s.job_heartbeat_s < s.job_lease_s
    assert s.job_retry_base_s <= s.job_retry_max_s


@pytest.mark.parametrize("heartbeat_s", [60.0, 61.0])
def test_heartbeat_must_be_shorter_than_the_lease(heartbeat_s: float) -> None:
    with pytest.raises(ValidationError) as err:
        Settings(job_lease_s=60.0, job_heartbeat_s=heartbeat_s)
    text = str(err.value)
    assert "MAGBIAS_JOB_HEARTBEAT_S" in text and "MAGBIAS_JOB_LEASE_S" in text


def test_retry_base_must_not_exceed_the_cap() -> None:
    with pytest.raises(ValidationError) as err:
        Settings(job_retry_base_s=120.0, job_retry_max_s=60.0)
    text = str(err.value)
    assert "MAGBIAS_JOB_RETRY_BASE_S" in text and "MAGBIAS_JOB_RETRY_MAX_S" in text
    s = Settings(job_retry_base_s=60.0, job_retry_max_s=60.0)  # equal is a constant delay
    assert s.job_retry_base_s == s.job_retry_max_s == 60.0


def test_cross_field_checks_apply_to_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MAGBIAS_JOB_LEASE_S", "5")
    monkeypatch.setenv("MAGBIAS_JOB_HEARTBEAT_S", "10")
    with pytest.raises(ValidationError, match="MAGBIAS_JOB_HEARTBEAT_S"):
        Settings()


def test_sqlite_strict_writes_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MAGBIAS_SQLITE_STRICT_WRITES", "0")
    assert Settings().sqlite_strict_writes is False
    monkeypatch.setenv("MAGBIAS_SQLITE_STRICT_WRITES", "1")
    assert Settings().sqlite_strict_writes is True


@pytest.mark.parametrize("strict", [True, False])
def test_engine_for_applies_the_write_guard_setting(tmp_path: Path, strict: bool) -> None:
    url = f"sqlite:///{tmp_path / 'g.db'}"
    upgrade_head(url)
    engine = engine_for(Settings(database_url=url, sqlite_strict_writes=strict))
    try:
        with make_sessionmaker(engine)() as s:
            s.execute(select(ApiKey.id)).all()  # a read first: the transaction is deferred
            if strict:
                with pytest.raises(DeferredWriteError):
                    create_key(s, name="late", role="viewer")
            else:
                create_key(s, name="late", role="viewer")  # alone, nothing goes stale
                assert s.execute(select(ApiKey.name)).scalars().all() == ["late"]
    finally:
        engine.dispose()
