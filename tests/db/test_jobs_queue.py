"""The database job queue on SQLite and PostgreSQL: claim order, leases and their expiry,
fencing of a worker that lost its lease, retries with backoff, dead and failed jobs, release,
and concurrent claimers that never take the same job."""

from __future__ import annotations

import datetime as dt
import threading
import time
from collections import Counter

import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from app.db import queue
from app.db.jobs_models import Job
from app.db.models import Spacecraft
from app.db.retry import RetryStrategy
from app.db.session import make_engine, make_sessionmaker

T0 = dt.datetime(2026, 3, 20, 12, 0, 0, tzinfo=dt.UTC)
LEASE_S = 30.0


def at(seconds: float) -> dt.datetime:
    return T0 + dt.timedelta(seconds=seconds)


def _enqueue(sessions: sessionmaker[Session], n: int = 1, **kw: object) -> list[int]:
    ids = []
    with sessions() as s:
        for i in range(n):
            job = queue.enqueue(
                s,
                kind=str(kw.get("kind", "test")),
                params={"i": i},
                max_attempts=int(kw.get("max_attempts", 3)),  # type: ignore[call-overload]
                now=at(i * 0.001),
            )
            ids.append(job.id)
    return ids


def _job(sessions: sessionmaker[Session], job_id: int) -> Job:
    with sessions() as s:
        return queue.get_job(s, job_id)


def test_claim_oldest_first_and_nothing_twice(sessions: sessionmaker[Session]) -> None:
    ids = _enqueue(sessions, 3)
    got = [queue.claim(sessions, f"w{i}", lease_s=LEASE_S, now=at(1)) for i in range(4)]
    assert [c.id if c else None for c in got] == [*ids, None]
    c0 = got[0]
    assert c0 is not None and c0.attempt == 1 and c0.worker_id == "w0" and c0.params == {"i": 0}
    j = _job(sessions, ids[0])
    assert j.status == "running" and j.worker_id == "w0" and j.attempts == 1
    assert j.lease_expires_at == at(1 + LEASE_S)


def test_job_not_due_before_scheduled_at(sessions: sessionmaker[Session]) -> None:
    with sessions() as s:
        job = queue.enqueue(s, kind="t", params={}, max_attempts=1, scheduled_at=at(100), now=at(0))
    assert queue.claim(sessions, "w", lease_s=LEASE_S, now=at(99.9)) is None
    c = queue.claim(sessions, "w", lease_s=LEASE_S, now=at(100))
    assert c is not None and c.id == job.id


def test_expired_lease_is_claimed_again_and_old_worker_is_fenced(
    sessions: sessionmaker[Session],
) -> None:
    (jid,) = _enqueue(sessions)
    first = queue.claim(sessions, "dead-worker", lease_s=LEASE_S, now=at(0))
    assert first is not None
    # within the lease nobody else gets it
    assert queue.claim(sessions, "w2", lease_s=LEASE_S, now=at(LEASE_S - 0.01)) is None
    second = queue.claim(sessions, "w2", lease_s=LEASE_S, now=at(LEASE_S + 0.01))
    assert second is not None and second.id == jid and second.attempt == 2
    assert second.previous_error is not None and "dead-worker" in second.previous_error
    # the first worker can no longer heartbeat, complete, fail or release the job
    assert not queue.heartbeat(sessions, first, lease_s=LEASE_S)
    stored: list[int] = []
    assert not queue.complete(sessions, first, lambda s: stored.append(1) or {"x": 1})
    assert stored == []
    assert queue.fail(sessions, first, "x", retryable=True, strategy=RetryStrategy()) is None
    assert not queue.release(sessions, first)
    # the new owner completes it
    assert queue.complete(sessions, second, lambda s: {"ok": True}, now=at(LEASE_S + 5))
    j = _job(sessions, jid)
    assert (j.status, j.result, j.attempts, j.finished_at) == (
        "succeeded",
        {"ok": True},
        2,
        at(LEASE_S + 5),
    )


def test_heartbeat_extends_the_lease(sessions: sessionmaker[Session]) -> None:
    _enqueue(sessions)
    c = queue.claim(sessions, "w1", lease_s=LEASE_S, now=at(0))
    assert c is not None
    assert queue.heartbeat(sessions, c, lease_s=LEASE_S, progress="half way", now=at(20))
    assert _job(sessions, c.id).progress == "half way"
    # the original lease would have expired at 30 s; the heartbeat moved it to 50 s
    assert queue.claim(sessions, "w2", lease_s=LEASE_S, now=at(40)) is None
    assert queue.claim(sessions, "w2", lease_s=LEASE_S, now=at(50.01)) is not None


def test_retries_with_exponential_backoff_then_dead(sessions: sessionmaker[Session]) -> None:
    strategy = RetryStrategy(max_attempts=3, base_s=10.0, factor=2.0, max_s=3600.0)
    (jid,) = _enqueue(sessions, max_attempts=3)
    now = 0.0
    waits = []
    for attempt in (1, 2, 3):
        c = queue.claim(sessions, "w", lease_s=LEASE_S, now=at(now))
        assert c is not None and c.attempt == attempt
        decision = queue.fail(
            sessions, c, f"boom {attempt}", retryable=True, strategy=strategy, now=at(now)
        )
        j = _job(sessions, jid)
        assert j.error == f"boom {attempt}"
        if attempt < 3:
            assert decision == "retry" and j.status == "queued" and j.worker_id is None
            wait = (j.scheduled_at - at(now)).total_seconds()
            waits.append(wait)
            assert queue.claim(sessions, "w", lease_s=LEASE_S, now=at(now + wait - 0.01)) is None
            now += wait
        else:
            assert decision == "dead" and j.status == "dead" and j.finished_at == at(now)
    assert waits == [10.0, 20.0]
    assert queue.claim(sessions, "w", lease_s=LEASE_S, now=at(now + 1e6)) is None


def test_input_error_fails_without_retry(sessions: sessionmaker[Session]) -> None:
    (jid,) = _enqueue(sessions, max_attempts=5)
    c = queue.claim(sessions, "w", lease_s=LEASE_S, now=at(0))
    assert c is not None
    assert queue.fail(sessions, c, "bad input", retryable=False, strategy=RetryStrategy()) == (
        "failed"
    )
    j = _job(sessions, jid)
    assert (j.status, j.attempts, j.error) == ("failed", 1, "bad input")
    assert queue.claim(sessions, "w", lease_s=LEASE_S, now=at(1e6)) is None


def test_release_gives_the_attempt_back(sessions: sessionmaker[Session]) -> None:
    (jid,) = _enqueue(sessions)
    c = queue.claim(sessions, "w1", lease_s=LEASE_S, now=at(0))
    assert c is not None and queue.release(sessions, c, now=at(5))
    j = _job(sessions, jid)
    assert (j.status, j.attempts, j.worker_id, j.scheduled_at) == ("queued", 0, None, at(5))
    again = queue.claim(sessions, "w2", lease_s=LEASE_S, now=at(5))
    assert again is not None and again.attempt == 1


def test_complete_rolls_back_when_store_raises(sessions: sessionmaker[Session]) -> None:
    (jid,) = _enqueue(sessions)
    c = queue.claim(sessions, "w", lease_s=LEASE_S, now=at(0))
    assert c is not None

    def store(s: Session) -> dict[str, object]:
        s.add(Spacecraft(name="side-effect", norad_id=1, config={}))
        s.flush()
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        queue.complete(sessions, c, store)
    with sessions() as s:
        assert s.execute(select(func.count()).select_from(Spacecraft)).scalar_one() == 0
    assert _job(sessions, jid).status == "running"  # still owned: the worker records the failure


def test_api_status_and_listing(sessions: sessionmaker[Session]) -> None:
    ids = _enqueue(sessions, 3, max_attempts=1)
    c = queue.claim(sessions, "w", lease_s=LEASE_S, now=at(1))
    assert c is not None
    queue.fail(sessions, c, "x", retryable=True, strategy=RetryStrategy(max_attempts=1))
    with sessions() as s:
        failed, n_failed = queue.list_jobs(s, status="failed")
        dead, _ = queue.list_jobs(s, status="dead")
        queued, n_queued = queue.list_jobs(s, status="queued")
        counts = queue.counts_by_status(s)
    assert [j.id for j in failed] == [ids[0]] == [j.id for j in dead] and n_failed == 1
    assert queue.API_STATUS["dead"] == "failed"
    assert sorted(j.id for j in queued) == ids[1:] and n_queued == 2
    assert counts == {"queued": 2, "running": 0, "succeeded": 0, "failed": 0, "dead": 1}


def test_retry_strategy() -> None:
    s = RetryStrategy(max_attempts=4, base_s=3.0, factor=3.0, max_s=50.0)
    assert [s.delay_s(a) for a in (1, 2, 3, 4)] == [3.0, 9.0, 27.0, 50.0]
    assert [s.decide(a, retryable=True) for a in (1, 3, 4, 9)] == ["retry", "retry", "dead", "dead"]
    assert s.decide(1, retryable=False) == "failed"
    assert s.decide(1, retryable=True, max_attempts=1) == "dead"
    with pytest.raises(ValueError):
        RetryStrategy(max_attempts=0)
    with pytest.raises(ValueError):
        s.delay_s(0)


def test_concurrent_claimers_never_share_a_job(
    sessions: sessionmaker[Session], db_url: str
) -> None:
    """Real concurrent claims: each thread has its own engine (own connections); every job is
    claimed exactly once, and all are claimed."""
    n_jobs, workers = 60, 4
    ids = _enqueue(sessions, n_jobs)
    claimed: list[tuple[str, int]] = []
    lock = threading.Lock()
    barrier = threading.Barrier(workers)
    errors: list[BaseException] = []

    def run(name: str) -> None:
        engine = make_engine(db_url)
        f = make_sessionmaker(engine)
        try:
            barrier.wait()
            while True:
                c = queue.claim(f, name, lease_s=LEASE_S)
                if c is None:
                    return
                with lock:
                    claimed.append((name, c.id))
                assert queue.complete(f, c, lambda s: {"by": name})
        except BaseException as exc:
            errors.append(exc)
        finally:
            engine.dispose()

    threads = [threading.Thread(target=run, args=(f"w{i}",)) for i in range(workers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors, errors
    per_job = Counter(j for _, j in claimed)
    assert sorted(per_job) == ids and set(per_job.values()) == {1}
    with sessions() as s:
        rows = s.execute(select(Job.id, Job.result)).all()
    owners = {jid: dict(res)["by"] for jid, res in rows}
    assert owners == {jid: name for name, jid in claimed}
    if db_url.startswith("postgresql"):
        # with SKIP LOCKED the claimers ran side by side: several of them got work
        assert len({name for name, _ in claimed}) >= 2


def test_postgres_claim_skips_a_locked_job_without_waiting(
    sessions: sessionmaker[Session], db_url: str
) -> None:
    """While another transaction holds the oldest job's row lock (a claimer between its
    SELECT and its UPDATE), a claim takes the next job at once instead of waiting."""
    if not db_url.startswith("postgresql"):
        pytest.skip("row locks: PostgreSQL")
    ids = _enqueue(sessions, 2)
    with sessions() as holder:
        holder.execute(select(Job.id).where(Job.id == ids[0]).with_for_update())
        start = time.monotonic()
        c = queue.claim(sessions, "w", lease_s=LEASE_S, now=at(1))
        waited_s = time.monotonic() - start
        holder.rollback()
    assert c is not None and c.id == ids[1]
    assert waited_s < 2.0
    again = queue.claim(sessions, "w", lease_s=LEASE_S, now=at(1))
    assert again is not None and again.id == ids[0]
