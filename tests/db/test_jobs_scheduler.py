"""The recalibration scheduler: cron slots (UTC), idempotent enqueueing across schedulers
(including concurrent ones on PostgreSQL), one job for slots missed while down, no slot before
the spacecraft existed, and the data range of the job."""

from __future__ import annotations

import datetime as dt
import threading
from typing import Any

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.db.jobs_models import Job
from app.db.models import Spacecraft
from app.db.session import make_engine, make_sessionmaker
from app.jobs.scheduler import Scheduler, latest_slot
from app.services.spacecraft import validate_config
from app.settings import Settings

UTC = dt.UTC


def d(*a: int) -> dt.datetime:
    return dt.datetime(*a, tzinfo=UTC)  # type: ignore[misc]


@pytest.fixture
def settings(db_url: str) -> Settings:
    return Settings(database_url=db_url, demo=False, job_max_attempts=2)


def add_spacecraft(
    sessions: sessionmaker[Session],
    *,
    schedule: str = "0 2 * * *",
    lookback_days: float = 3,
    created: dt.datetime = d(2026, 1, 1),
    name: str = "SAT",
) -> int:
    cfg = validate_config({"estimation": {"schedule": schedule, "lookback_days": lookback_days}})
    with sessions() as s:
        sc = Spacecraft(name=name, norad_id=1, config=cfg, created_at=created, updated_at=created)
        s.add(sc)
        s.commit()
        return sc.id


def jobs(sessions: sessionmaker[Session]) -> list[Job]:
    with sessions() as s:
        return list(s.execute(select(Job).order_by(Job.id)).scalars())


def test_latest_slot() -> None:
    assert latest_slot("0 2 * * *", d(2026, 3, 20, 2, 0, 0)) == d(2026, 3, 20, 2)
    assert latest_slot("0 2 * * *", d(2026, 3, 20, 1, 59, 59)) == d(2026, 3, 19, 2)
    assert latest_slot("0 2 * * *", d(2026, 3, 20, 15, 30)) == d(2026, 3, 20, 2)
    assert latest_slot("*/15 * * * *", d(2026, 3, 20, 15, 44, 59)) == d(2026, 3, 20, 15, 30)
    # an aware non-UTC "now" is the same instant: the slot is still taken in UTC
    tz = dt.timezone(dt.timedelta(hours=9))
    assert latest_slot("0 2 * * *", dt.datetime(2026, 3, 20, 12, 0, tzinfo=tz)) == d(2026, 3, 20, 2)


def test_tick_enqueues_the_slot_once(sessions: sessionmaker[Session], settings: Settings) -> None:
    sc = add_spacecraft(sessions, lookback_days=2.5)
    sched = Scheduler(sessions, settings)
    first = sched.tick(now=d(2026, 3, 20, 2, 0, 30))
    assert len(first) == 1
    assert sched.tick(now=d(2026, 3, 20, 2, 1)) == []
    # another scheduler (its own memory) for the same slot: ON CONFLICT DO NOTHING
    assert Scheduler(sessions, settings).tick(now=d(2026, 3, 20, 3)) == []
    (job,) = jobs(sessions)
    assert (job.id, job.spacecraft_id, job.kind, job.status) == (
        first[0],
        sc,
        "estimation",
        "queued",
    )
    assert job.schedule_slot == d(2026, 3, 20, 2)
    assert job.max_attempts == 2
    p: dict[str, Any] = job.params
    assert p["trigger"] == "schedule" and p["method"] is None
    assert p["to_unix"] == d(2026, 3, 20, 2).timestamp()
    assert p["from_unix"] == d(2026, 3, 20, 2).timestamp() - 2.5 * 86400
    assert p["config"]["estimation"]["lookback_days"] == 2.5
    # the next night: a new slot, a new job
    assert len(sched.tick(now=d(2026, 3, 21, 2, 0, 1))) == 1
    assert [j.schedule_slot for j in jobs(sessions)] == [d(2026, 3, 20, 2), d(2026, 3, 21, 2)]


def test_missed_slots_give_one_job(sessions: sessionmaker[Session], settings: Settings) -> None:
    add_spacecraft(sessions)
    Scheduler(sessions, settings).tick(now=d(2026, 3, 20, 2, 5))
    # down from the 20th to the 24th at noon: the slots of the 21st..24th were missed
    new = Scheduler(sessions, settings).tick(now=d(2026, 3, 24, 12))
    assert len(new) == 1
    assert [j.schedule_slot for j in jobs(sessions)] == [d(2026, 3, 20, 2), d(2026, 3, 24, 2)]


def test_no_slot_before_the_spacecraft_existed(
    sessions: sessionmaker[Session], settings: Settings
) -> None:
    add_spacecraft(sessions, created=d(2026, 3, 20, 10))
    sched = Scheduler(sessions, settings)
    assert sched.tick(now=d(2026, 3, 20, 11)) == []  # the 02:00 slot predates it
    assert len(sched.tick(now=d(2026, 3, 21, 2))) == 1


def test_each_spacecraft_its_own_schedule(
    sessions: sessionmaker[Session], settings: Settings
) -> None:
    a = add_spacecraft(sessions, schedule="0 2 * * *", name="A")
    b = add_spacecraft(sessions, schedule="30 */6 * * *", name="B")
    Scheduler(sessions, settings).tick(now=d(2026, 3, 20, 13))
    slots = {j.spacecraft_id: j.schedule_slot for j in jobs(sessions)}
    assert slots == {a: d(2026, 3, 20, 2), b: d(2026, 3, 20, 12, 30)}


def test_concurrent_schedulers_enqueue_once(
    sessions: sessionmaker[Session], settings: Settings, db_url: str
) -> None:
    """Six schedulers with their own connections tick the same slots at the same moment."""
    for i in range(5):
        add_spacecraft(sessions, name=f"S{i}")
    now = d(2026, 3, 20, 2, 0, 10)
    barrier = threading.Barrier(6)
    results: list[list[int]] = []
    errors: list[BaseException] = []

    def run() -> None:
        engine = make_engine(db_url)
        try:
            sched = Scheduler(make_sessionmaker(engine), settings)
            barrier.wait()
            results.append(sched.tick(now=now))
        except BaseException as exc:
            errors.append(exc)
        finally:
            engine.dispose()

    threads = [threading.Thread(target=run) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors, errors
    created = sorted(j for r in results for j in r)
    all_jobs = jobs(sessions)
    assert created == [j.id for j in all_jobs] and len(all_jobs) == 5
    assert len({j.spacecraft_id for j in all_jobs}) == 5
