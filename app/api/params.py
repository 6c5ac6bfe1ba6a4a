"""Query parameter helpers."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from app.services.errors import InvalidInputError
from calib_core import timeutil

#: Unix seconds in the accepted range, for request schemas (a JSON number, never a bool)
UnixSeconds = Annotated[
    float,
    Field(strict=True, ge=timeutil.TIME_MIN_UNIX_S, lt=timeutil.TIME_MAX_UNIX_S),
]


def parse_time(value: str | float | None, name: str, *, location: str = "query") -> float | None:
    """``from``/``to`` (query or body): :func:`calib_core.timeutil.parse_time`, the one rule of
    every endpoint; None (absent) stays None, anything else out of the rule answers 422 naming
    the field ``<location>.<name>``."""
    if value is None:
        return None
    try:
        return timeutil.parse_time(value)
    except ValueError as exc:
        field = f"{location}.{name}"
        raise InvalidInputError(
            f"{field}: {exc}", errors=[{"field": field, "message": str(exc)}]
        ) from None
