"""Engines and sessions for SQLite (embedded default) and PostgreSQL (psycopg 3).

SQLite: WAL journal, ``busy_timeout`` and foreign keys are set on every connection. The driver's
own transaction handling is switched off and SQLAlchemy emits ``BEGIN`` itself, so that reads
belong to the transaction too; a session opened with :func:`write_session` starts with
``BEGIN IMMEDIATE`` (the write lock is taken first, waiting up to ``busy_timeout``), which
serialises check-then-insert sequences between connections.

Every transaction that writes must start as a writer: in WAL mode a deferred transaction that
has read and then writes fails at once with "database is locked" when another connection has
committed meanwhile (its snapshot is stale; the busy timeout does not apply). HTTP requests get
a writer session for every method but GET/HEAD/OPTIONS (``app.api.deps``); other writers use
:func:`write_session`. On an engine made with ``strict_writes`` (the setting
``MAGBIAS_SQLITE_STRICT_WRITES``, which the test suite sets) a write after a read in a deferred
transaction raises :class:`DeferredWriteError` instead of succeeding only while nothing else
writes.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, cast

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DisconnectionError
from sqlalchemy.orm import Session, sessionmaker

from app.settings import Settings

SQLITE_BUSY_TIMEOUT_MS = 30_000
_IMMEDIATE = "magbias_sqlite_immediate"
_TX = "magbias_sqlite_tx"  # connection.info key: "immediate", "deferred" or "deferred-read"
_WRITES = ("INSERT", "UPDATE", "DELETE", "REPLACE")


class DeferredWriteError(RuntimeError):
    """A write after a read in a transaction that did not start with ``BEGIN IMMEDIATE``."""


def make_engine(
    url: str,
    *,
    strict_writes: bool | None = None,
    ping_idle_s: float | None = None,
    **kwargs: Any,
) -> Engine:
    """An engine for ``url`` (``sqlite:///path`` or ``postgresql+psycopg://...``).

    ``strict_writes`` (SQLite): raise :class:`DeferredWriteError` on a write after a read in a
    deferred transaction; None: the ``MAGBIAS_SQLITE_STRICT_WRITES`` setting of the environment.
    ``ping_idle_s`` (PostgreSQL): a pooled connection that has been idle in the pool longer
    than this is pinged before it is handed out, and replaced when the server has dropped it
    (None: :data:`PING_IDLE_S`; 0: ping at every checkout, like ``pool_pre_ping``).
    """
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        if strict_writes is None:
            strict_writes = Settings().sqlite_strict_writes
        connect_args = {"timeout": SQLITE_BUSY_TIMEOUT_MS / 1000.0, "check_same_thread": False}
        connect_args.update(kwargs.pop("connect_args", {}))
        engine = create_engine(u, connect_args=connect_args, **kwargs)
        _configure_sqlite(engine, strict_writes=strict_writes)
        return engine
    connect_args = {"connect_timeout": 5}
    connect_args.update(kwargs.pop("connect_args", {}))
    engine = create_engine(u, connect_args=connect_args, **kwargs)
    if not kwargs.get("pool_pre_ping"):
        _ping_when_idle(engine, PING_IDLE_S if ping_idle_s is None else ping_idle_s)
    return engine


def engine_for(settings: Settings) -> Engine:
    """The engine of ``MAGBIAS_DATABASE_URL``, with the settings' SQLite write guard and
    PostgreSQL idle ping."""
    return make_engine(
        settings.database_url,
        strict_writes=settings.sqlite_strict_writes,
        ping_idle_s=settings.db_ping_idle_s,
    )


#: seconds a pooled PostgreSQL connection may sit idle and still be handed out unchecked
PING_IDLE_S = 1.0
_RETURNED = "magbias_returned_monotonic"


def _ping_when_idle(engine: Engine, idle_s: float) -> None:
    """Ping (the dialect's ``SELECT 1``) a pooled connection at checkout only when it has
    been idle longer than ``idle_s``; a dropped one raises ``DisconnectionError``, on which
    the pool discards it and connects anew. A connection that went back to the pool a moment
    ago (every request of a busy server) is handed out without the extra round trip that
    ``pool_pre_ping`` costs at every checkout."""

    @event.listens_for(engine, "connect")
    @event.listens_for(engine, "checkin")
    def _mark(_dbapi_conn: Any, record: Any) -> None:
        if record is not None:
            record.info[_RETURNED] = time.monotonic()

    @event.listens_for(engine, "checkout")
    def _check(dbapi_conn: Any, record: Any, _proxy: Any) -> None:
        if time.monotonic() - record.info.get(_RETURNED, 0.0) <= idle_s:
            return
        try:
            engine.dialect.do_ping(dbapi_conn)
        except Exception as exc:
            if engine.dialect.is_disconnect(cast(Any, exc), dbapi_conn, None):
                raise DisconnectionError(f"pooled connection dropped: {exc}") from exc
            raise


def _configure_sqlite(engine: Engine, *, strict_writes: bool) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        dbapi_conn.isolation_level = None  # autocommit in the driver; BEGIN emitted below
        cur = dbapi_conn.cursor()
        try:
            cur.execute(f"PRAGMA busy_timeout = {SQLITE_BUSY_TIMEOUT_MS}")
            cur.execute("PRAGMA foreign_keys = ON")
            if engine.url.database not in (None, "", ":memory:"):
                cur.execute("PRAGMA journal_mode = WAL")
                cur.execute("PRAGMA synchronous = NORMAL")
        finally:
            cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        immediate = conn.get_execution_options().get(_IMMEDIATE, False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")
        conn.info[_TX] = "immediate" if immediate else "deferred"

    @event.listens_for(engine, "before_cursor_execute")
    def _on_execute(conn: Any, _cur: Any, statement: str, *_args: Any) -> None:
        state = conn.info.get(_TX)
        if state is None or state == "immediate" or not conn.in_transaction():
            return
        verb = statement.lstrip().split(None, 1)[0].upper() if statement.strip() else ""
        if verb in ("SELECT", "WITH"):
            conn.info[_TX] = "deferred-read"
        elif verb in _WRITES and state == "deferred-read" and strict_writes:
            raise DeferredWriteError(
                "a write after a read in a deferred SQLite transaction; open the session "
                f"with write_session(): {statement[:80]!r}"
            )

    @event.listens_for(engine, "commit")
    @event.listens_for(engine, "rollback")
    def _on_end(conn: Any) -> None:
        conn.info.pop(_TX, None)


#: execution options of a connection whose transactions start with ``BEGIN IMMEDIATE`` on SQLite
#: (ignored elsewhere), e.g. ``engine.connect().execution_options(**WRITER)``
WRITER: dict[str, Any] = {_IMMEDIATE: True}


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(bind=engine, expire_on_commit=False, autoflush=False)


def make_read_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions for reads only (the key lookup of every request, the current bias, the
    history). On PostgreSQL their connections are in autocommit: a read is one round trip
    instead of three (``BEGIN``, the query, and the ``ROLLBACK`` when the session closes;
    0.88 -> 0.47 ms for the key lookup, 0.51 -> 0.38 ms of CPU), and each statement sees the
    data committed before it began, as each statement of a READ COMMITTED transaction does.
    The pool sets the connection back to transactions when it is returned. On SQLite, the
    ordinary sessions."""
    if engine.dialect.name != "postgresql":
        return make_sessionmaker(engine)
    return make_sessionmaker(engine.execution_options(isolation_level="AUTOCOMMIT"))


@contextmanager
def write_session(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session whose transaction starts as a writer (SQLite ``BEGIN IMMEDIATE``).

    Every later transaction of the session (after a commit) starts as a writer too. On
    PostgreSQL this is an ordinary session: callers lock rows with ``SELECT ... FOR UPDATE``.
    """
    with open_write_session(factory) as session:
        yield session


def open_write_session(factory: sessionmaker[Session]) -> Session:
    """The session of :func:`write_session`, its transaction begun; the caller closes it."""
    bind = factory.kw.get("bind")
    if not isinstance(bind, Engine):
        raise TypeError("write_session needs a sessionmaker bound to an Engine")
    # every transaction of this session (also those after a commit) starts as a writer
    session = factory(bind=bind.execution_options(**WRITER))
    try:
        session.connection()  # BEGIN (IMMEDIATE) now: the lock is held from the first read
    except BaseException:
        session.close()
        raise
    return session


def is_postgres(session: Session) -> bool:
    return session.get_bind().dialect.name == "postgresql"
