"""Nightly recalibration: per spacecraft, at its ``estimation.schedule`` (cron, UTC), enqueue an
estimation over the ``lookback_days`` before the slot.

Each tick (every ``MAGBIAS_SCHEDULER_POLL_S``) computes, per spacecraft, the latest slot at or
before now and enqueues its job with ``INSERT ... ON CONFLICT (spacecraft_id, schedule_slot) DO
NOTHING``: a slot is enqueued once however many schedulers run, and a scheduler started after
slots were missed enqueues only the latest of them (one job, not one per missed day). Slots
before the spacecraft was registered are ignored. The job snapshots the spacecraft's
configuration; its data range is [slot - lookback_days, slot].

Each tick also emits ``spacecraft.stale`` once per stale period (app.services.stale).
"""

from __future__ import annotations

import datetime as dt
import logging
import threading
from collections.abc import Callable

from croniter import croniter
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.db import queue
from app.db.models import Spacecraft
from app.db.session import write_session
from app.db.types import utcnow
from app.services import stale
from app.services.estimates import estimation_params
from app.settings import Settings
from calib_core import SECONDS_PER_DAY

_log = logging.getLogger("magbias.scheduler")
DEFAULT_SCHEDULE = "0 2 * * *"
DEFAULT_LOOKBACK_DAYS = 3.0


def latest_slot(schedule: str, now: dt.datetime) -> dt.datetime:
    """The latest time at or before ``now`` matching the cron ``schedule`` (UTC, aware)."""
    ref = now.astimezone(dt.UTC) + dt.timedelta(microseconds=1)
    slot: dt.datetime = croniter(schedule, ref).get_prev(dt.datetime)
    return slot.astimezone(dt.UTC)


class Scheduler:
    """Enqueues due recalibration slots; :meth:`tick` once, :meth:`run` until stopped."""

    def __init__(self, factory: sessionmaker[Session], settings: Settings) -> None:
        self.factory = factory
        self.settings = settings
        self._stop = threading.Event()
        #: spacecraft id -> latest slot known to be enqueued (saves the database round trips)
        self._seen: dict[int, dt.datetime] = {}

    def stop(self) -> None:
        self._stop.set()

    def tick(self, now: dt.datetime | None = None) -> list[int]:
        """Enqueue every spacecraft's latest due slot not yet enqueued; the new job ids."""
        t = now or utcnow()
        new: list[int] = []
        with self.factory() as s:
            rows = s.execute(
                select(Spacecraft.id, Spacecraft.config, Spacecraft.created_at).order_by(
                    Spacecraft.id
                )
            ).all()
        for sc_id, config, created_at in rows:
            try:
                job_id = self._one(int(sc_id), dict(config or {}), created_at, t)
            except Exception as exc:
                _log.warning(
                    "spacecraft %s not scheduled: %s", sc_id, exc, extra={"spacecraft_id": sc_id}
                )
                continue
            if job_id is not None:
                new.append(job_id)
        self.stale(t)
        return new

    def stale(self, now: dt.datetime) -> list[int]:
        """Emit ``spacecraft.stale`` where due (app.services.stale); the new event ids."""
        out: list[int] = []
        with write_session(self.factory) as s:
            for sc in list(s.execute(select(Spacecraft).order_by(Spacecraft.id)).scalars()):
                try:
                    ev = stale.check(s, sc, now)
                except Exception as exc:
                    _log.warning("stale check of spacecraft %s failed: %s", sc.id, exc)
                    s.rollback()
                    continue
                if ev is not None:
                    out.append(int(ev.id))
                    s.commit()
        return out

    def _one(
        self, sc_id: int, config: dict[str, object], created_at: dt.datetime, now: dt.datetime
    ) -> int | None:
        est = dict(config.get("estimation") or {})  # type: ignore[call-overload]
        schedule = str(est.get("schedule") or DEFAULT_SCHEDULE)
        lookback_days = float(est.get("lookback_days") or DEFAULT_LOOKBACK_DAYS)
        slot = latest_slot(schedule, now)
        if slot < created_at or self._seen.get(sc_id) == slot:
            return None
        to_unix = slot.timestamp()
        params = estimation_params(
            config=config,
            method=None,
            from_unix=to_unix - lookback_days * SECONDS_PER_DAY,
            to_unix=to_unix,
            trigger="schedule",
        )
        params["schedule"] = schedule
        with write_session(self.factory) as s:
            job_id = queue.enqueue_slot(
                s,
                spacecraft_id=sc_id,
                slot=slot,
                kind="estimation",
                params=params,
                max_attempts=self.settings.job_max_attempts,
                now=now,
            )
        self._seen[sc_id] = slot
        if job_id is not None:
            _log.info(
                "recalibration enqueued",
                extra={
                    "spacecraft_id": sc_id,
                    "job_id": job_id,
                    "slot": slot.isoformat(),
                    "schedule": schedule,
                },
            )
        return job_id

    def run(self) -> None:
        _log.info("scheduler started")
        while not self._stop.is_set():
            try:
                self.tick()
            except Exception as exc:
                _log.warning("scheduler tick failed: %s", exc)
            self._stop.wait(self.settings.scheduler_poll_s)
        _log.info("scheduler stopped")


def run_scheduler_process(once: bool = False, say: Callable[[str], None] = _log.info) -> int:
    """``magbias scheduler``: tick until SIGTERM/SIGINT (``once``: one tick, then ``say`` how
    many jobs it enqueued)."""
    from .process import role_process

    with role_process(Scheduler) as sched:
        if once:
            new = sched.tick()
            say(f"enqueued {len(new)} recalibration job(s)")
        else:
            sched.run()
    return 0
