"""Retry decisions for failed job attempts: a small strategy object.

An attempt that fails with an input error (the data or the request is wrong: retrying cannot
help) fails the job at once. Any other error is retried after an exponential backoff,
``base_s * factor**(attempt - 1)`` capped at ``max_s``, until ``max_attempts`` attempts have
been made; then the job is dead, with the last error kept.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Decision = Literal["retry", "failed", "dead"]


@dataclass(frozen=True)
class RetryStrategy:
    max_attempts: int = 3
    base_s: float = 10.0
    factor: float = 2.0
    max_s: float = 3600.0

    def __post_init__(self) -> None:
        if self.max_attempts < 1:
            raise ValueError("max_attempts must be >= 1")
        if self.base_s < 0 or self.max_s < 0 or self.factor < 1:
            raise ValueError("base_s and max_s must be >= 0 and factor >= 1")

    def delay_s(self, attempt: int) -> float:
        """Wait before the attempt after ``attempt`` (1-based) failed."""
        if attempt < 1:
            raise ValueError("attempt is 1-based")
        return float(min(self.max_s, self.base_s * self.factor ** (attempt - 1)))

    def decide(self, attempt: int, *, retryable: bool, max_attempts: int | None = None) -> Decision:
        """What to do after attempt number ``attempt`` failed (``max_attempts``: the job's own
        limit, default the strategy's)."""
        if not retryable:
            return "failed"
        limit = self.max_attempts if max_attempts is None else max_attempts
        return "retry" if attempt < limit else "dead"
