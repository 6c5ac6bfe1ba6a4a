"""The errors of pass parsing: the public ones (HTTP 413/415/422) and the internal cell error."""

from __future__ import annotations


class PassValidationError(ValueError):
    """A pass that breaks the format (HTTP 400/422). ``row`` is the 1-based sample index (the
    first data row is row 1), ``line`` the CSV physical line (the header is line 1), ``column``
    the column name (or a comma-joined group such as ``bx,by,bz``); each may be None."""

    def __init__(
        self,
        message: str,
        *,
        row: int | None = None,
        line: int | None = None,
        column: str | None = None,
    ) -> None:
        self.row = row
        self.line = line
        self.column = column
        self.reason = message
        parts: list[str] = []
        if row is not None:
            parts.append(f"row {row}" + (f" (line {line})" if line is not None else ""))
        elif line is not None:
            parts.append(f"line {line}")
        if column is not None:
            parts.append(f"column {column!r}")
        super().__init__((", ".join(parts) + ": " if parts else "") + message)


class PassTooLarge(ValueError):  # noqa: N818 (name fixed by the API)
    """More samples (or, ``unit="bytes ..."``, more decoded bytes) than the limit (HTTP 413)."""

    def __init__(
        self, samples: int, limit: int, *, at_least: bool = False, unit: str = "samples"
    ) -> None:
        self.samples = samples
        self.limit = limit
        more = "at least " if at_least else ""
        super().__init__(f"pass has {more}{samples} {unit}, more than the limit of {limit}")


class UnsupportedContentType(ValueError):  # noqa: N818 (name fixed by the API)
    """A body content type that is not a pass format (HTTP 415)."""


class CellError(Exception):
    """A problem at a 0-based row index of one column; converted to PassValidationError."""

    def __init__(self, index: int, column: str | None, message: str) -> None:
        super().__init__(message)
        self.index = index
        self.column = column
        self.message = message


def show(value: object, limit: int = 40) -> str:
    """``repr(value)`` cut to ``limit`` characters, for messages."""
    s = repr(value)
    return s if len(s) <= limit else s[: limit - 3] + "..."
