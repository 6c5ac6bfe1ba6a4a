"""Stale spacecraft: no estimate for ``STALE_LOOKBACKS`` lookback periods plus a day.

The dashboard shows the state (app.ui.views) and the scheduler emits ``spacecraft.stale``
once per stale period: the period starts when the newest estimate's epoch (or, with no
estimate, the spacecraft's registration) is older than the limit, and ends with a newer
estimate. The event names the estimate (``latest_estimate_id``, null with none); one is
emitted only when no ``spacecraft.stale`` event of that spacecraft names the same estimate,
so a restarted scheduler does not repeat it.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.jobs_models import Estimate
from app.db.models import Spacecraft
from app.db.oploop_models import Event
from calib_core import SECONDS_PER_DAY, unix_to_iso

from . import events

#: an estimate older than this many lookback periods (plus a day) is stale
STALE_LOOKBACKS = 2.0
DEFAULT_LOOKBACK_DAYS = 3.0


def limit_s(lookback_days: float) -> float:
    """Seconds without an estimate after which a spacecraft is stale."""
    return (STALE_LOOKBACKS * lookback_days + 1.0) * SECONDS_PER_DAY


def lookback_days_of(config: dict[str, Any] | None) -> float:
    est = (config or {}).get("estimation") or {}
    return float(est.get("lookback_days") or DEFAULT_LOOKBACK_DAYS)


def _latest(session: Session, spacecraft_id: int) -> Estimate | None:
    return session.execute(
        select(Estimate)
        .where(Estimate.spacecraft_id == spacecraft_id)
        .order_by(Estimate.epoch_unix.desc(), Estimate.id.desc())
        .limit(1)
    ).scalar_one_or_none()


def _already_told(session: Session, spacecraft_id: int, estimate_id: int | None) -> bool:
    last = session.execute(
        select(Event)
        .where(Event.spacecraft_id == spacecraft_id, Event.type == "spacecraft.stale")
        .order_by(Event.id.desc())
        .limit(1)
    ).scalar_one_or_none()
    return last is not None and last.data.get("latest_estimate_id") == estimate_id


def check(session: Session, sc: Spacecraft, now: dt.datetime) -> Event | None:
    """Emit ``spacecraft.stale`` for ``sc`` when it is stale and not yet told in this stale
    period (flushed, not committed); the event or None."""
    latest = _latest(session, sc.id)
    since = latest.epoch_unix if latest is not None else sc.created_at.timestamp()
    lookback = lookback_days_of(sc.config)
    if now.timestamp() - since <= limit_s(lookback):
        return None
    est_id = None if latest is None else int(latest.id)
    if _already_told(session, sc.id, est_id):
        return None
    data = {
        "name": sc.name,
        "latest_estimate_id": est_id,
        "latest_epoch": None if latest is None else unix_to_iso(latest.epoch_unix),
        "since": unix_to_iso(since),
        "limit_days": limit_s(lookback) / SECONDS_PER_DAY,
    }
    return events.emit(session, "spacecraft.stale", data, spacecraft_id=sc.id, now=now)
