"""Query parameter helpers."""

from __future__ import annotations

import math

from app.errors import InvalidInputError
from calib_core import iso_to_unix


def parse_time(value: str | None, name: str) -> float | None:
    """``from``/``to``: ISO 8601 (UTC if no offset) or Unix seconds; None stays None."""
    if value is None or value == "":
        return None
    try:
        t = float(value)
    except ValueError:
        try:
            t = iso_to_unix(value)
        except ValueError:
            raise InvalidInputError(
                f"query parameter '{name}': {value!r} is neither ISO 8601 nor Unix seconds",
                errors=[{"field": f"query.{name}", "message": "not ISO 8601 or Unix seconds"}],
            ) from None
    if not math.isfinite(t):
        raise InvalidInputError(
            f"query parameter '{name}' must be finite",
            errors=[{"field": f"query.{name}", "message": "not finite"}],
        )
    return t
