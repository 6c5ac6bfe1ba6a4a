"""Per-key rate limits of uploads and estimation requests (``limits``, moving window).

``MAGBIAS_UPLOAD_RATE_LIMIT`` and ``MAGBIAS_ESTIMATION_RATE_LIMIT`` take the ``limits``
notation (``120/minute``, ``10/second;1000/day``); an empty value switches the limit off.
Counters live in the server process (each ``magbias serve`` process counts on its own). An
exceeded limit answers 429 problem+json with ``Retry-After``, before the body is read.
"""

from __future__ import annotations

import math
import time

from limits import RateLimitItem, parse_many
from limits.storage import MemoryStorage
from limits.strategies import MovingWindowRateLimiter

from app.errors import RateLimitedError
from app.services.auth import Principal
from app.settings import Settings

#: rate-limited kinds of call -> the setting that limits them
KINDS = {"upload": "upload_rate_limit", "estimation": "estimation_rate_limit"}


class RateLimits:
    def __init__(self, settings: Settings) -> None:
        self._limiter = MovingWindowRateLimiter(MemoryStorage())
        self._items: dict[str, list[RateLimitItem]] = {
            kind: parse_many(getattr(settings, attr)) if getattr(settings, attr) else []
            for kind, attr in KINDS.items()
        }

    def hit(self, kind: str, principal: Principal) -> None:
        """Count one call of ``kind`` by ``principal``; RateLimitedError (429) if over."""
        who = str(principal.key_id)
        for item in self._items[kind]:
            if not self._limiter.hit(item, kind, who):
                stats = self._limiter.get_window_stats(item, kind, who)
                wait = max(1, math.ceil(stats.reset_time - time.time()))
                raise RateLimitedError(
                    f"{kind} rate limit of key {principal.name!r} reached ({item}); "
                    f"retry in {wait} s",
                    retry_after_s=wait,
                )
