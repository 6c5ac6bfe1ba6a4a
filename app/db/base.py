"""Declarative base with a constraint naming convention (stable names for Alembic)."""

from __future__ import annotations

from sqlalchemy import BigInteger, Integer, MetaData
from sqlalchemy.orm import DeclarativeBase

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


#: the type of every id column: 64-bit; on SQLite INTEGER, which is 64-bit there and keeps a
#: primary key the rowid (so ids still come from SQLite's rowid allocation)
BigId = BigInteger().with_variant(Integer(), "sqlite")
