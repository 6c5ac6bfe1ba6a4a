"""The job worker: claims jobs from the database queue and runs them.

In-process (``magbias serve``, a thread) or as processes (``magbias worker``; any number at
once, on any number of machines sharing a PostgreSQL database).

For each claimed job the worker runs the task in a thread of its own while a heartbeat thread
extends the lease every ``MAGBIAS_JOB_HEARTBEAT_S``; the result is stored in the job's fenced
completion. On SIGTERM/SIGINT the worker stops claiming and gives the current job
``MAGBIAS_WORKER_SHUTDOWN_GRACE_S`` to finish; past that (or on a second signal) it releases
the job (queued again, the attempt not counted) and exits. A worker that dies without
releasing (SIGKILL, power loss) stops heartbeating: once its lease expires another worker
claims the job again.

The job events (``job.started`` with the claim, ``job.succeeded`` with the completion,
``job.failed`` / ``job.dead`` with the end of a failed job; app.services.events) are written in
the transaction of the state change they report, so they are committed or rolled back with it.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import traceback
import uuid
from collections.abc import Mapping
from typing import Any

import tenacity
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

from app.db import queue
from app.db.retry import Decision, RetryStrategy
from app.services import events
from app.settings import Settings

from .tasks import NON_RETRYABLE, StoreFn, Task, TaskContext, run_estimation
from .webhook_task import run_webhook

#: job kind -> task
TASKS: dict[str, Task] = {"estimation": run_estimation, "webhook": run_webhook}

_log = logging.getLogger("magbias.jobs")


#: a finished job's result (or its failure) is written back through brief database outages:
#: the work is done, so it is worth a few seconds of retries before the lease runs out
_transient_db_retry = tenacity.retry(
    retry=tenacity.retry_if_exception_type(OperationalError),
    stop=tenacity.stop_after_attempt(5),
    wait=tenacity.wait_exponential(multiplier=0.2, max=5.0),
    reraise=True,
    before_sleep=lambda rs: _log.warning(
        "database error writing a job outcome, retrying: %s",
        rs.outcome.exception() if rs.outcome else "",
    ),
)


def _started(session: Session, job: queue.ClaimedJob) -> None:
    """``job.started`` with the claim, unless no attempt is left (the job is declared dead at
    once, without running)."""
    if job.attempt <= job.max_attempts:
        events.job_started(session, job)


def new_worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def strategy_from(settings: Settings) -> RetryStrategy:
    return RetryStrategy(
        max_attempts=settings.job_max_attempts,
        base_s=settings.job_retry_base_s,
        max_s=settings.job_retry_max_s,
    )


class _Heartbeat(threading.Thread):
    """Extends the lease of one job until stopped, and writes the job's progress messages
    (:meth:`report`) as they come, so that the job's own thread never waits for the database;
    sets ``lost`` if the lease was lost."""

    def __init__(
        self,
        factory: sessionmaker[Session],
        job: queue.ClaimedJob,
        lease_s: float,
        every_s: float,
    ) -> None:
        super().__init__(name=f"heartbeat-{job.id}", daemon=True)
        self.factory, self.job, self.lease_s, self.every_s = factory, job, lease_s, every_s
        self.done = threading.Event()
        self.lost = threading.Event()
        self._kick = threading.Event()
        self._pending: str | None = None

    def report(self, message: str) -> None:
        """Record ``message`` as the job's progress (soon, from this thread; a newer message
        replaces one not yet written)."""
        self._pending = message
        self._kick.set()

    def stop(self) -> None:
        self.done.set()
        self._kick.set()

    def run(self) -> None:
        due = time.monotonic() + self.every_s
        while True:
            self._kick.wait(max(0.0, due - time.monotonic()))
            self._kick.clear()
            if self.done.is_set():
                return
            message, self._pending = self._pending, None
            if message is None and time.monotonic() < due:
                continue
            due = time.monotonic() + self.every_s
            try:
                if not queue.heartbeat(
                    self.factory, self.job, lease_s=self.lease_s, progress=message
                ):
                    self.lost.set()
                    _log.warning(
                        "lease lost", extra={"job_id": self.job.id, "worker_id": self.job.worker_id}
                    )
                    return
            except Exception as exc:  # the database may be briefly unreachable: keep trying
                _log.warning(
                    "heartbeat failed: %s", exc, extra={"job_id": self.job.id}, exc_info=False
                )


class Worker:
    """Claims and runs jobs until :meth:`stop` is called."""

    def __init__(
        self,
        factory: sessionmaker[Session],
        settings: Settings,
        *,
        worker_id: str | None = None,
        tasks: Mapping[str, Task] | None = None,
        strategy: RetryStrategy | None = None,
        wake: threading.Event | None = None,
    ) -> None:
        self.factory = factory
        self.settings = settings
        self.worker_id = worker_id or new_worker_id()
        self.tasks: Mapping[str, Task] = TASKS if tasks is None else tasks
        self.strategy = strategy or strategy_from(settings)
        self._stop = threading.Event()
        self._hurry = threading.Event()
        #: set to end an idle wait at once (a job was enqueued in this process)
        self._wake = wake or threading.Event()
        self.jobs_run = 0

    # -- control ------------------------------------------------------------------------------

    def stop(self, *, hurry: bool = False) -> None:
        """Stop claiming; the current job gets the grace period (none if ``hurry``)."""
        if self._stop.is_set() or hurry:
            self._hurry.set()
        self._stop.set()
        self._wake.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def run(self) -> None:
        """Claim and run jobs until stopped (polls every ``MAGBIAS_WORKER_POLL_S`` when idle)."""
        _log.info("worker started", extra={"worker_id": self.worker_id})
        while not self._stop.is_set():
            try:
                ran = self.run_once()
            except Exception as exc:
                _log.warning("worker loop error: %s", exc, extra={"worker_id": self.worker_id})
                ran = False
            if not ran:
                self._wake.wait(self.settings.worker_poll_s)
                self._wake.clear()
        _log.info("worker stopped", extra={"worker_id": self.worker_id, "jobs": self.jobs_run})

    def run_once(self) -> bool:
        """Claim one due job and run it to its end. False when nothing was due."""
        if self._stop.is_set():
            return False
        job = queue.claim(
            self.factory, self.worker_id, lease_s=self.settings.job_lease_s, on_claim=_started
        )
        if job is None:
            return False
        self.jobs_run += 1
        self._execute(job)
        return True

    # -- one job ------------------------------------------------------------------------------

    def _extra(self, job: queue.ClaimedJob, **more: Any) -> dict[str, Any]:
        return {
            "job_id": job.id,
            "kind": job.kind,
            "spacecraft_id": job.spacecraft_id,
            "attempt": job.attempt,
            "worker_id": self.worker_id,
            **more,
        }

    def _fail(self, job: queue.ClaimedJob, error: str, retryable: bool) -> Decision | None:
        """Record a failed attempt (retry, failed or dead, by the retry strategy; None when
        the lease was lost)."""
        return queue.fail(
            self.factory,
            job,
            error,
            retryable=retryable,
            strategy=self.strategy,
            on_final=events.job_ended_badly,
        )

    def _refuse(self, job: queue.ClaimedJob, error: str, *, retryable: bool, outcome: str) -> None:
        """End a job that is not run (no attempt left, or a kind this worker lacks)."""
        self._fail(job, error, retryable)
        _log.error("job %s: %s", outcome, error, extra=self._extra(job))

    def _execute(self, job: queue.ClaimedJob) -> None:
        start = time.monotonic()
        if job.previous_error and job.attempt > 1:
            _log.info("job resumed: %s", job.previous_error, extra=self._extra(job))
        if job.attempt > job.max_attempts:
            # its worker died during the last attempt allowed
            note = f"{job.previous_error or 'lease expired'}; no attempt left"
            self._refuse(job, note, retryable=True, outcome="dead")
            return
        task = self.tasks.get(job.kind)
        if task is None:
            err = f"unknown job kind {job.kind!r}; this worker runs {sorted(self.tasks)}"
            self._refuse(job, err, retryable=False, outcome="failed")
            return
        _log.info("job started", extra=self._extra(job))
        beat = _Heartbeat(
            self.factory, job, self.settings.job_lease_s, self.settings.job_heartbeat_s
        )
        beat.start()
        box: dict[str, Any] = {}

        def progress(msg: str) -> None:
            _log.info("job progress: %s", msg, extra=self._extra(job))
            beat.report(msg)

        ctx = TaskContext(factory=self.factory, job=job, settings=self.settings, progress=progress)
        runner = threading.Thread(
            target=self._run_task, args=(task, ctx, box), name=f"job-{job.id}", daemon=True
        )
        runner.start()
        finished = self._wait(runner)
        beat.stop()
        beat.join(timeout=self.settings.job_lease_s)
        if not finished:
            released = queue.release(self.factory, job)
            _log.warning(
                "job released at shutdown" if released else "job abandoned (lease already lost)",
                extra=self._extra(job),
            )
            return
        if beat.lost.is_set():
            _log.warning("job result dropped: lease lost", extra=self._extra(job))
            return
        elapsed = time.monotonic() - start
        if "error" in box:
            self._record_failure(job, box["error"], box["trace"], elapsed)
            return
        store: StoreFn = box["store"]
        try:
            ok = _transient_db_retry(queue.complete)(
                self.factory, job, store, on_done=events.job_succeeded
            )
        except Exception as exc:
            self._record_failure(job, exc, traceback.format_exc(), elapsed)
            return
        if ok:
            _log.info("job succeeded", extra=self._extra(job, duration_s=round(elapsed, 3)))
        else:
            _log.warning("job result dropped: lease lost", extra=self._extra(job))

    @staticmethod
    def _run_task(task: Task, ctx: TaskContext, box: dict[str, Any]) -> None:
        try:
            box["store"] = task(ctx)
        except BaseException as exc:  # reported by the worker thread
            box["error"] = exc
            box["trace"] = traceback.format_exc()

    def _wait(self, runner: threading.Thread) -> bool:
        """Wait for the task; False if shutdown grace ran out first."""
        deadline: float | None = None
        while True:
            runner.join(timeout=0.2)
            if not runner.is_alive():
                return True
            if self._stop.is_set():
                if deadline is None:
                    deadline = time.monotonic() + self.settings.worker_shutdown_grace_s
                    _log.info(
                        "shutting down: waiting up to %.0f s for the current job",
                        self.settings.worker_shutdown_grace_s,
                        extra={"worker_id": self.worker_id},
                    )
                if self._hurry.is_set() or time.monotonic() >= deadline:
                    return False

    def _record_failure(
        self, job: queue.ClaimedJob, exc: BaseException, trace: str, elapsed: float
    ) -> None:
        retryable = not isinstance(exc, NON_RETRYABLE)
        message = str(exc) or type(exc).__name__
        error = message if not retryable else f"{type(exc).__name__}: {message}"
        decision = _transient_db_retry(self._fail)(job, error, retryable)
        extra = self._extra(job, duration_s=round(elapsed, 3), decision=decision)
        if decision == "retry":
            _log.warning(
                "job attempt failed, retry in %.0f s: %s",
                self.strategy.delay_s(job.attempt),
                error,
                extra=extra,
            )
        elif decision is None:
            _log.warning("job failure dropped: lease lost: %s", error, extra=extra)
        else:
            _log.error("job %s: %s", decision, error, extra={**extra, "trace": trace[-4000:]})


def run_worker_process(once: bool = False, concurrency: int = 1) -> int:
    """``magbias worker``: run jobs until SIGTERM/SIGINT (``once``: at most one job each);
    ``concurrency`` > 1: that many worker processes (app.jobs.pool). Each limits its BLAS
    threads to ``MAGBIAS_WORKER_BLAS_THREADS``."""
    from app.settings import get_settings

    from .pool import limit_blas_threads, run_worker_pool
    from .process import role_process

    blas_threads = get_settings().worker_blas_threads
    if concurrency > 1:
        return run_worker_pool(concurrency, once=once, blas_threads=blas_threads)
    limit_blas_threads(blas_threads)
    with role_process(Worker) as worker:
        if once:
            worker.run_once()
        else:
            worker.run()
    return 0
