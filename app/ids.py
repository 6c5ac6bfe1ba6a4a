"""Ids in paths and queries: positive 64-bit integers (the id columns are 64-bit on PostgreSQL;
a larger number answers 422 naming the parameter, an unknown one 404)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Path, Query

MAX_ID = 2**63 - 1

#: a path id: a positive 64-bit integer
Id = Annotated[int, Path(ge=1, le=MAX_ID, description="a positive 64-bit id")]


def id_query(description: str) -> Any:
    """A query parameter holding an id (positive 64-bit integer)."""
    return Query(ge=1, le=MAX_ID, description=description)
