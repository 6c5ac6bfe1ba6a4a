"""Alembic environment: the URL comes from the Config (app.db.migrate) or MAGBIAS_DATABASE_URL,
the target metadata from the ORM models."""

from __future__ import annotations

from typing import Any

from alembic import context

from app.db import Base  # the package registers every table on Base.metadata
from app.db.session import WRITER, make_engine
from app.db.types import UtcDateTime

config = context.config
target_metadata = Base.metadata


def _url() -> str:
    url = config.attributes.get("database_url")
    if url:
        return str(url)
    from app.settings import Settings

    return Settings().database_url


def _render_item(type_: str, obj: Any, autogen_context: Any) -> str | bool:
    """Autogenerate renders our UtcDateTime as the plain type it stores."""
    if type_ == "type" and isinstance(obj, UtcDateTime):
        return "sa.DateTime(timezone=True)"
    return False


def run_migrations_offline() -> None:
    context.configure(
        url=_url(),
        target_metadata=target_metadata,
        literal_binds=True,
        render_item=_render_item,
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        context.configure(
            connection=connection, target_metadata=target_metadata, render_item=_render_item
        )
        with context.begin_transaction():
            context.run_migrations()
        return
    engine = make_engine(_url())
    try:
        # a writer from the start: two processes migrating at once take turns (SQLite)
        with engine.connect().execution_options(**WRITER) as conn:
            sqlite = conn.dialect.name == "sqlite"
            context.configure(
                connection=conn,
                target_metadata=target_metadata,
                render_as_batch=sqlite,
                render_item=_render_item,
                # app.db.session emits BEGIN itself on SQLite, so DDL is transactional there too:
                # a failed migration leaves the schema as it was
                transactional_ddl=True,
            )
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
