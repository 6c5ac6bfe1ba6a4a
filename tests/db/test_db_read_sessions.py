"""Read sessions (app.db.session.make_read_sessionmaker): on PostgreSQL every statement is its
own transaction (autocommit: no BEGIN and no ROLLBACK round trips), and the pooled connection
is back in transactions for the ordinary sessions that use it next."""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import Engine, text
from sqlalchemy.orm import Session, sessionmaker

from app.db.session import make_engine, make_read_sessionmaker, make_sessionmaker
from tests.helpers import PG_URL


@pytest.fixture
def engine() -> Iterator[Engine]:
    assert PG_URL is not None
    eng = make_engine(PG_URL, pool_size=1, max_overflow=0)  # one connection, shared by both
    try:
        yield eng
    finally:
        eng.dispose()


def _two_transaction_starts(factory: sessionmaker[Session]) -> tuple[dt.datetime, dt.datetime]:
    """now() (the start of the current transaction) at two statements 20 ms apart."""
    with factory() as s:
        first = s.execute(text("SELECT now()")).scalar_one()
        time.sleep(0.02)
        second = s.execute(text("SELECT now()")).scalar_one()
    return first, second


@pytest.mark.postgres
@pytest.mark.skipif(PG_URL is None, reason="MAGBIAS_TEST_POSTGRES_URL is not set")
def test_read_session_statements_are_transactions_of_their_own(engine: Engine) -> None:
    first, second = _two_transaction_starts(make_read_sessionmaker(engine))
    assert second > first  # each statement began a transaction of its own


@pytest.mark.postgres
@pytest.mark.skipif(PG_URL is None, reason="MAGBIAS_TEST_POSTGRES_URL is not set")
def test_ordinary_sessions_keep_their_transaction_after_a_read(engine: Engine) -> None:
    read, ordinary = make_read_sessionmaker(engine), make_sessionmaker(engine)
    _two_transaction_starts(read)
    first, second = _two_transaction_starts(ordinary)  # the same pooled connection
    assert first == second  # one transaction: the connection was reset on return
    with ordinary() as s:
        s.execute(text("CREATE TEMP TABLE read_session_probe (x int)"))
        s.execute(text("INSERT INTO read_session_probe VALUES (1)"))
        s.rollback()
        gone = s.execute(
            text("SELECT count(*) FROM pg_tables WHERE tablename = 'read_session_probe'")
        ).scalar_one()
    assert gone == 0  # rolled back: the write was inside a transaction


def test_sqlite_read_sessions_are_the_ordinary_ones(tmp_path: Path) -> None:
    eng = make_engine(f"sqlite:///{tmp_path}/r.db")
    try:
        assert make_read_sessionmaker(eng).kw["bind"] is eng
    finally:
        eng.dispose()
