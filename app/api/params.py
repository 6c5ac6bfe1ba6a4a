"""Query parameter helpers."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from app.errors import InvalidInputError
from calib_core import TIME_MAX_UNIX_S, TIME_MIN_UNIX_S
from calib_core import parse_time as parse_time_value

#: Unix seconds in the accepted range, for request schemas (a JSON number, never a bool)
UnixSeconds = Annotated[
    float,
    Field(strict=True, ge=TIME_MIN_UNIX_S, lt=TIME_MAX_UNIX_S),
]


def parse_time(value: str | float | None, name: str, *, location: str = "query") -> float | None:
    """``from``/``to`` (query or body): :func:`calib_core.timeutil.parse_time`, the one rule of
    every endpoint; None (absent) stays None, anything else out of the rule answers 422 naming
    the field ``<location>.<name>``."""
    if value is None:
        return None
    try:
        return parse_time_value(value)
    except ValueError as exc:
        field = f"{location}.{name}"
        raise InvalidInputError(
            f"{field}: {exc}", errors=[{"field": field, "message": str(exc)}]
        ) from None
