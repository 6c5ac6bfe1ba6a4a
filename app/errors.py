"""The one exception hierarchy of the service; every layer may import it (it imports nothing).

Every error carries the HTTP status, a stable problem ``slug`` (RFC 9457 ``type`` is
``urn:magbias:problem:<slug>``), a title and a detail; ``app.api.problems`` turns them into
``application/problem+json`` answers in one handler. Driver errors are translated into these
in the repository code.
"""

from __future__ import annotations

from typing import Any


class ServiceError(Exception):
    status: int = 500
    slug: str = "internal-error"
    title: str = "Internal error"

    def __init__(self, detail: str, *, extra: dict[str, Any] | None = None) -> None:
        super().__init__(detail)
        self.detail = detail
        self.extra: dict[str, Any] = dict(extra or {})
        self.headers: dict[str, str] = {}


class NotFoundError(ServiceError):
    status = 404
    slug = "not-found"
    title = "Not found"


class ConflictError(ServiceError):
    status = 409
    slug = "conflict"
    title = "Conflict"


class DuplicateNameError(ConflictError):
    slug = "duplicate-name"
    title = "Name already in use"


class PassOverlapError(ConflictError):
    slug = "pass-overlap"
    title = "Pass overlaps a stored pass"

    def __init__(self, detail: str, *, stored_pass_id: int) -> None:
        super().__init__(detail, extra={"stored_pass_id": stored_pass_id})
        self.stored_pass_id = stored_pass_id


class InvalidInputError(ServiceError):
    """A request whose content is invalid; ``errors`` lists ``{field, message}`` items."""

    status = 422
    slug = "invalid-input"
    title = "Invalid input"

    def __init__(self, detail: str, *, errors: list[dict[str, Any]] | None = None) -> None:
        super().__init__(detail, extra={"errors": errors or []})


class InvalidTleError(InvalidInputError):
    slug = "invalid-tle"
    title = "Invalid TLE"


class InvalidEphemerisError(InvalidInputError):
    slug = "invalid-ephemeris"
    title = "Invalid ephemeris"


class PassInvalidError(ServiceError):
    """A pass that breaks a rule of docs/telemetry.md; ``errors`` lists ``{row, line, column,
    message}``."""

    status = 422
    slug = "invalid-pass"
    title = "Invalid telemetry pass"

    def __init__(
        self, detail: str, *, row: int | None, line: int | None, column: str | None
    ) -> None:
        err = {"row": row, "line": line, "column": column, "message": detail}
        super().__init__(detail, extra={"errors": [err]})


class PayloadTooLargeError(ServiceError):
    status = 413
    slug = "payload-too-large"
    title = "Payload too large"


class UnsupportedMediaTypeError(ServiceError):
    status = 415
    slug = "unsupported-media-type"
    title = "Unsupported media type"


class UnauthorizedError(ServiceError):
    status = 401
    slug = "unauthorized"
    title = "Unauthorized"

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.headers = {"WWW-Authenticate": "Bearer"}


class ForbiddenError(ServiceError):
    status = 403
    slug = "forbidden"
    title = "Forbidden"


class UnavailableError(ServiceError):
    """The database (or another dependency) is unreachable: try again after ``Retry-After``."""

    status = 503
    slug = "unavailable"
    title = "Service unavailable"

    def __init__(self, detail: str, *, retry_after_s: int = 5) -> None:
        super().__init__(detail)
        self.headers = {"Retry-After": str(retry_after_s)}


class RateLimitedError(ServiceError):
    status = 429
    slug = "rate-limited"
    title = "Too many requests"

    def __init__(self, detail: str, *, retry_after_s: int) -> None:
        super().__init__(detail, extra={"retry_after_s": retry_after_s})
        self.headers = {"Retry-After": str(retry_after_s)}


class UploadMemoryBusyError(UnavailableError):
    """Concurrent uploads hold the upload memory budget (MAGBIAS_UPLOAD_MEMORY_BYTES): try again
    after ``Retry-After``; nothing was stored."""

    slug = "upload-memory-busy"
    title = "Upload memory budget in use"
