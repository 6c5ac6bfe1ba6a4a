"""What free text the service stores: names of spacecraft and keys, and attitude-mode labels.

One rule for both databases (PostgreSQL refuses NUL in text; SQLite would keep it):

- a *name* (spacecraft, API key) is 1-200 characters with no control character (Unicode
  category Cc: NUL, tabs, newlines, DEL, ...) and no leading or trailing whitespace;
- a *mode label* is 1-64 characters under the same rule.

:data:`NAME_PATTERN` is the same rule as a regular expression for request schemas (so the
OpenAPI document states it); :func:`text_problem` is the check the service layer and the
upload parsers call.
"""

from __future__ import annotations

import re
import unicodedata

MAX_NAME_CHARS = 200
MAX_MODE_LABEL_CHARS = 64
#: no control character, no surrounding whitespace (JSON Schema / pydantic ``pattern``)
NAME_PATTERN = r"^[^\s\x00-\x1f\x7f-\x9f](?:[^\x00-\x1f\x7f-\x9f]*[^\s\x00-\x1f\x7f-\x9f])?$"
_NAME_RE = re.compile(NAME_PATTERN)


def text_problem(value: str, *, max_chars: int) -> str | None:
    """Why ``value`` is not acceptable as a name or label, or None when it is."""
    if value == "":
        return "empty"
    if len(value) > max_chars:
        return f"longer than {max_chars} characters"
    for ch in value:
        if unicodedata.category(ch) == "Cc":
            return f"contains the control character U+{ord(ch):04X}"
    if value != value.strip():
        return "has leading or trailing whitespace"
    if _NAME_RE.match(value) is None:  # defensive: the pattern and the loop state one rule
        return "contains a character that is not allowed"
    return None


def name_problem(value: str) -> str | None:
    """Why ``value`` is not a valid spacecraft or key name, or None."""
    return text_problem(value, max_chars=MAX_NAME_CHARS)


def mode_label_problem(label: str) -> str | None:
    """Why ``label`` is not a valid attitude-mode label, or None."""
    return text_problem(label, max_chars=MAX_MODE_LABEL_CHARS)


def require_name(value: str, field: str = "name") -> str:
    """``value`` if it is a valid name, else InvalidInputError (422) naming ``field``."""
    from app.errors import InvalidInputError

    problem = name_problem(value)
    if problem is not None:
        raise InvalidInputError(
            f"{field}: {problem}", errors=[{"field": field, "message": problem}]
        )
    return value
