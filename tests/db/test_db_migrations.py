"""The migrated schema matches the ORM models, on SQLite and PostgreSQL; migrations go down and
up again; the SQLite connection settings are in force."""

from __future__ import annotations

from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect, text

import app.db.models  # noqa: F401
from app.db.base import Base
from app.db.migrate import alembic_config, current_revision, head_revision, upgrade_head
from app.db.session import make_engine


def _diff(url: str) -> list[object]:
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            ctx = MigrationContext.configure(
                conn, opts={"compare_type": True, "compare_server_default": True}
            )
            return list(compare_metadata(ctx, Base.metadata))
    finally:
        engine.dispose()


def test_migrated_schema_matches_models(db_url: str) -> None:
    assert _diff(db_url) == []
    engine = make_engine(db_url)
    try:
        assert current_revision(engine) == head_revision()
        names = set(inspect(engine).get_table_names())
        assert {"spacecraft", "tles", "passes", "pass_data", "api_keys"} <= names
    finally:
        engine.dispose()


def test_downgrade_and_upgrade_again(db_url: str) -> None:
    cfg = alembic_config(db_url)
    command.downgrade(cfg, "base")
    engine = make_engine(db_url)
    try:
        assert "passes" not in inspect(engine).get_table_names()
    finally:
        engine.dispose()
    upgrade_head(db_url)
    upgrade_head(db_url)  # idempotent
    assert _diff(db_url) == []


def test_sqlite_pragmas(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'p.db'}"
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            assert conn.execute(text("PRAGMA journal_mode")).scalar_one() == "wal"
            assert conn.execute(text("PRAGMA foreign_keys")).scalar_one() == 1
            assert conn.execute(text("PRAGMA busy_timeout")).scalar_one() >= 5000
    finally:
        engine.dispose()
