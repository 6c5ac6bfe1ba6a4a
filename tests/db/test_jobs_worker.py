"""The worker with tasks given to it: success, retried failures ending dead, input errors that
fail at once, heartbeats that keep a long job, graceful shutdown (finish within the grace
period or release), and a job left by a dead worker picked up by another."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.db import queue
from app.db.jobs_models import Job
from app.db.session import write_session
from app.jobs.tasks import StoreFn, TaskContext
from app.jobs.worker import Worker
from app.settings import Settings
from calib_core import EstimationInputError


def fast_settings(db_url: str, **kw: Any) -> Settings:
    base: dict[str, Any] = {
        "database_url": db_url,
        "demo": False,
        "job_lease_s": 2.0,
        "job_heartbeat_s": 0.2,
        "worker_poll_s": 0.05,
        "job_retry_base_s": 0.0,
        "job_max_attempts": 3,
        "worker_shutdown_grace_s": 5.0,
    }
    base.update(kw)
    return Settings(**base)


def enqueue(sessions: sessionmaker[Session], kind: str = "t", max_attempts: int = 3) -> int:
    with sessions() as s:
        return queue.enqueue(s, kind=kind, params={"x": 2}, max_attempts=max_attempts).id


def job(sessions: sessionmaker[Session], job_id: int) -> Any:
    with sessions() as s:
        return queue.get_job(s, job_id)


def ok_task(ctx: TaskContext) -> StoreFn:
    value = ctx.job.params["x"] * 21
    ctx.progress("computed")
    return lambda s: {"value": value}


def wait_for(pred: Callable[[], bool], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.02)


def test_success_stores_the_result(sessions: sessionmaker[Session], db_url: str) -> None:
    jid = enqueue(sessions)
    w = Worker(sessions, fast_settings(db_url), tasks={"t": ok_task})
    assert w.run_once() is True
    j = job(sessions, jid)
    assert (j.status, j.result, j.attempts, j.progress) == ("succeeded", {"value": 42}, 1, "done")
    assert j.finished_at >= j.started_at
    assert w.run_once() is False


def test_retryable_failure_is_retried_then_dead(
    sessions: sessionmaker[Session], db_url: str
) -> None:
    calls: list[int] = []

    def flaky(ctx: TaskContext) -> StoreFn:
        calls.append(ctx.job.attempt)
        raise RuntimeError(f"transient failure {ctx.job.attempt}")

    jid = enqueue(sessions, max_attempts=3)
    w = Worker(sessions, fast_settings(db_url), tasks={"t": flaky})
    assert w.run_once()
    j = job(sessions, jid)
    assert (j.status, j.attempts, j.error) == ("queued", 1, "RuntimeError: transient failure 1")
    assert w.run_once() and w.run_once()
    j = job(sessions, jid)
    assert (j.status, j.attempts) == ("dead", 3)
    assert j.error == "RuntimeError: transient failure 3"
    assert calls == [1, 2, 3]
    assert w.run_once() is False


def test_input_error_fails_at_once(sessions: sessionmaker[Session], db_url: str) -> None:
    def bad(ctx: TaskContext) -> StoreFn:
        raise EstimationInputError("attitude_ls needs attitude quaternions")

    jid = enqueue(sessions, max_attempts=3)
    w = Worker(sessions, fast_settings(db_url), tasks={"t": bad})
    assert w.run_once()
    j = job(sessions, jid)
    assert (j.status, j.attempts, j.error) == (
        "failed",
        1,
        "attitude_ls needs attitude quaternions",
    )


def test_unknown_kind_fails(sessions: sessionmaker[Session], db_url: str) -> None:
    jid = enqueue(sessions, kind="mystery")
    Worker(sessions, fast_settings(db_url), tasks={"t": ok_task}).run_once()
    j = job(sessions, jid)
    assert j.status == "failed" and "mystery" in j.error


def test_failure_while_storing_is_retried(sessions: sessionmaker[Session], db_url: str) -> None:
    def store_fails(ctx: TaskContext) -> StoreFn:
        def store(s: Session) -> dict[str, Any]:
            raise OSError("database write failed")

        return store

    jid = enqueue(sessions)
    Worker(sessions, fast_settings(db_url), tasks={"t": store_fails}).run_once()
    j = job(sessions, jid)
    assert (j.status, j.error) == ("queued", "OSError: database write failed")


def test_heartbeats_keep_a_job_longer_than_its_lease(
    sessions: sessionmaker[Session], db_url: str
) -> None:
    settings = fast_settings(db_url, job_lease_s=0.6, job_heartbeat_s=0.1)

    def slow(ctx: TaskContext) -> StoreFn:
        time.sleep(2.0)  # three leases long
        return lambda s: {"slow": True}

    jid = enqueue(sessions)
    w = Worker(sessions, settings, tasks={"t": slow})
    t = threading.Thread(target=w.run_once)
    t.start()
    wait_for(lambda: job(sessions, jid).status == "running")
    stolen = []
    while t.is_alive():
        c = queue.claim(sessions, "thief", lease_s=0.6)
        if c is not None:
            stolen.append(c)
        time.sleep(0.05)
    t.join()
    assert stolen == []
    j = job(sessions, jid)
    assert (j.status, j.attempts, j.result) == ("succeeded", 1, {"slow": True})


def test_job_of_a_dead_worker_is_run_by_another(
    sessions: sessionmaker[Session], db_url: str
) -> None:
    settings = fast_settings(db_url, job_lease_s=1.0)
    jid = enqueue(sessions)
    lost = queue.claim(sessions, "crashed-worker", lease_s=1.0)  # claimed, never heartbeats
    assert lost is not None
    w = Worker(sessions, settings, tasks={"t": ok_task})
    assert w.run_once() is False  # the lease still holds
    time.sleep(1.05)
    assert w.run_once() is True
    j = job(sessions, jid)
    assert (j.status, j.attempts, j.result) == ("succeeded", 2, {"value": 42})


def test_dead_worker_on_the_last_attempt_makes_the_job_dead(
    sessions: sessionmaker[Session], db_url: str
) -> None:
    settings = fast_settings(db_url, job_lease_s=0.2, job_heartbeat_s=0.1)
    jid = enqueue(sessions, max_attempts=1)
    assert queue.claim(sessions, "crashed-worker", lease_s=0.2) is not None
    time.sleep(0.25)
    ran: list[int] = []

    def never(ctx: TaskContext) -> StoreFn:
        ran.append(1)
        return lambda s: {}

    Worker(sessions, settings, tasks={"t": never}).run_once()
    j = job(sessions, jid)
    assert j.status == "dead" and ran == []
    assert "crashed-worker" in j.error and "no attempt left" in j.error


class _Gate:
    """A task that runs until the test opens the gate."""

    def __init__(self) -> None:
        self.started = threading.Event()
        self.gate = threading.Event()

    def __call__(self, ctx: TaskContext) -> StoreFn:
        self.started.set()
        self.gate.wait(30)
        return lambda s: {"finished": True}


def test_graceful_stop_finishes_the_current_job(
    sessions: sessionmaker[Session], db_url: str
) -> None:
    task = _Gate()
    jid = enqueue(sessions)
    enqueue(sessions)  # a second job: must not be claimed after the stop
    w = Worker(sessions, fast_settings(db_url, worker_shutdown_grace_s=10.0), tasks={"t": task})
    t = threading.Thread(target=w.run)
    t.start()
    assert task.started.wait(10)
    w.stop()
    time.sleep(0.3)
    assert t.is_alive()  # within the grace period: still finishing the job
    task.gate.set()
    t.join(10)
    assert not t.is_alive()
    assert job(sessions, jid).status == "succeeded"
    assert job(sessions, jid + 1).status == "queued" and job(sessions, jid + 1).attempts == 0


def test_stop_past_the_grace_period_releases_the_job(
    sessions: sessionmaker[Session], db_url: str
) -> None:
    task = _Gate()
    jid = enqueue(sessions)
    w = Worker(sessions, fast_settings(db_url, worker_shutdown_grace_s=0.3), tasks={"t": task})
    t = threading.Thread(target=w.run)
    t.start()
    try:
        assert task.started.wait(10)
        w.stop()
        t.join(5)
        assert not t.is_alive()
        j = job(sessions, jid)
        assert (j.status, j.attempts, j.worker_id) == ("queued", 0, None)
    finally:
        task.gate.set()
    # the abandoned task thread finishing late stores nothing: its lease is gone
    time.sleep(0.2)
    assert job(sessions, jid).status == "queued"
    # and the job runs normally later
    Worker(sessions, fast_settings(db_url), tasks={"t": ok_task}).run_once()
    j = job(sessions, jid)
    assert (j.status, j.attempts) == ("succeeded", 1)


def test_second_stop_skips_the_grace_period(sessions: sessionmaker[Session], db_url: str) -> None:
    task = _Gate()
    jid = enqueue(sessions)
    w = Worker(sessions, fast_settings(db_url, worker_shutdown_grace_s=60.0), tasks={"t": task})
    t = threading.Thread(target=w.run)
    t.start()
    try:
        assert task.started.wait(10)
        w.stop()
        w.stop()
        t.join(5)
        assert not t.is_alive()
        assert job(sessions, jid).status == "queued"
    finally:
        task.gate.set()


def test_idle_worker_is_woken_by_an_enqueue(sessions: sessionmaker[Session], db_url: str) -> None:
    """With a 30 s poll, a job enqueued by this process still starts at once."""
    w = Worker(
        sessions,
        fast_settings(db_url, worker_poll_s=30.0),
        tasks={"t": ok_task},
        wake=queue.ENQUEUED,
    )
    t = threading.Thread(target=w.run)
    t.start()
    try:
        time.sleep(0.3)  # the worker found nothing and is waiting
        start = time.monotonic()
        jid = enqueue(sessions)
        wait_for(lambda: job(sessions, jid).status == "succeeded", timeout_s=10)
        assert time.monotonic() - start < 5.0
    finally:
        w.stop()
        t.join(10)
    assert not t.is_alive()


def test_a_brief_database_outage_while_completing_does_not_lose_the_result(
    sessions: sessionmaker[Session], db_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from sqlalchemy.exc import OperationalError

    real_complete = queue.complete
    calls = {"n": 0}

    def flaky_complete(*args: Any, **kw: Any) -> Any:
        calls["n"] += 1
        if calls["n"] <= 2:
            raise OperationalError("UPDATE jobs ...", {}, Exception("connection reset"))
        return real_complete(*args, **kw)

    monkeypatch.setattr(queue, "complete", flaky_complete)
    jid = enqueue(sessions)
    assert Worker(sessions, fast_settings(db_url), tasks={"t": ok_task}).run_once()
    j = job(sessions, jid)
    assert calls["n"] == 3
    assert j.status == "succeeded" and j.attempts == 1  # not a second attempt
    assert j.result == {"value": 42}


def test_progress_is_written_while_the_task_runs_without_waiting_for_it(
    sessions: sessionmaker[Session], db_url: str
) -> None:
    """``ctx.progress`` returns at once, however busy the database (the heartbeat thread
    writes it): with the job row locked by another transaction the task goes on, and the
    message is in the row, while the task still runs, once the lock is gone."""
    jid = enqueue(sessions)
    started, go, release = threading.Event(), threading.Event(), threading.Event()
    timings: list[float] = []

    def reporting(ctx: TaskContext) -> StoreFn:
        started.set()
        assert go.wait(10.0)
        t0 = time.perf_counter()
        ctx.progress("first half")
        ctx.progress("second half")
        timings.append(time.perf_counter() - t0)
        assert release.wait(10.0)
        return lambda s: {"value": 1}

    settings = fast_settings(db_url, job_lease_s=120.0, job_heartbeat_s=60.0)
    w = Worker(sessions, settings, tasks={"t": reporting})
    runner = threading.Thread(target=w.run_once)
    runner.start()
    try:
        assert started.wait(10.0)
        with write_session(sessions) as blocker:  # SQLite: the write lock; PostgreSQL: the row
            blocker.execute(select(Job.id).where(Job.id == jid).with_for_update()).all()
            go.set()
            wait_for(lambda: bool(timings), timeout_s=5.0)
            assert timings[0] < 0.5  # two messages, no wait for the lock
            blocker.rollback()
        wait_for(lambda: job(sessions, jid).progress == "second half", timeout_s=10.0)
        assert job(sessions, jid).status == "running"
    finally:
        go.set()
        release.set()
        runner.join(40.0)
    j = job(sessions, jid)
    assert (j.status, j.progress, j.result) == ("succeeded", "done", {"value": 1})
