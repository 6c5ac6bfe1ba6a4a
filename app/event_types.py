"""The event types of webhooks and ``GET /events`` (docs/http.md, contract v2)."""

from __future__ import annotations

from collections.abc import Iterable

EVENT_TYPES: tuple[str, ...] = (
    "estimate.accepted",
    "bias.jump",
    "job.failed",
    "job.dead",
    "spacecraft.stale",
    "approval.created",
    "uplink.recorded",
    "job.started",
    "job.succeeded",
)


def check_event_types(types: Iterable[str]) -> list[str]:
    """The types, deduplicated in order; ValueError naming an unknown one."""
    out: list[str] = []
    for t in types:
        if t not in EVENT_TYPES:
            raise ValueError(f"unknown event type {t!r}; use any of {list(EVENT_TYPES)}")
        if t not in out:
            out.append(t)
    return out
