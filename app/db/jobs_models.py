"""ORM models of the background jobs and the bias estimates they produce.

``jobs`` is the work queue (app.db.queue): a job is claimed by one worker at a time through a
lease (``worker_id``, ``lease_expires_at``, renewed by heartbeats); the partial indexes on
``status`` keep the claim query cheap however many finished jobs accumulate. A recalibration job
of the scheduler carries its cron slot: the unique key (spacecraft_id, schedule_slot) makes
enqueueing a slot idempotent (NULLs never collide, so API jobs are unaffected).

``estimates`` holds one row per estimator result (``result`` is the full
``EstimateResult.to_dict()``); the columns used for selection (epoch, validity range, valid
axes, accepted, alert) are copied out of it. Times of validity are float64 Unix seconds UTC
(``*_unix``) like every sample time; bookkeeping timestamps are aware UTC datetimes.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    CheckConstraint,
    Double,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
    text,
)
from sqlalchemy.orm import Mapped, mapped_column

from .base import Base, BigId
from .types import UtcDateTime, utcnow

#: every state of a job; the API shows ``dead`` as ``failed`` (with ``dead: true``)
JOB_STATES: tuple[str, ...] = ("queued", "running", "succeeded", "failed", "dead")

_QUEUED = text("status = 'queued'")
_RUNNING = text("status = 'running'")


class Job(Base):
    """One unit of background work (kind ``estimation``)."""

    __tablename__ = "jobs"
    __table_args__ = (
        CheckConstraint(
            "status IN ('queued', 'running', 'succeeded', 'failed', 'dead')", name="status"
        ),
        UniqueConstraint("spacecraft_id", "schedule_slot"),
        # claim: due queued jobs, oldest first
        Index(
            "ix_jobs_queued_scheduled_at",
            "scheduled_at",
            "id",
            postgresql_where=_QUEUED,
            sqlite_where=_QUEUED,
        ),
        # claim: running jobs whose lease expired (their worker died)
        Index(
            "ix_jobs_running_lease_expires_at",
            "lease_expires_at",
            postgresql_where=_RUNNING,
            sqlite_where=_RUNNING,
        ),
        Index("ix_jobs_spacecraft_id_created_at", "spacecraft_id", "created_at"),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    kind: Mapped[str] = mapped_column(String(32))
    spacecraft_id: Mapped[int | None] = mapped_column(
        BigId, ForeignKey("spacecraft.id", ondelete="CASCADE"), nullable=True
    )
    status: Mapped[str] = mapped_column(String(16), default="queued")
    #: the task's arguments (for ``estimation``: method, from_unix, to_unix, config, trigger)
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    #: attempts started so far (a released job gives its attempt back)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer)
    #: not claimable before this time (retry backoff)
    scheduled_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)
    created_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)
    #: start of the current (or last) attempt
    started_at: Mapped[dt.datetime | None] = mapped_column(UtcDateTime(), nullable=True)
    finished_at: Mapped[dt.datetime | None] = mapped_column(UtcDateTime(), nullable=True)
    heartbeat_at: Mapped[dt.datetime | None] = mapped_column(UtcDateTime(), nullable=True)
    lease_expires_at: Mapped[dt.datetime | None] = mapped_column(UtcDateTime(), nullable=True)
    worker_id: Mapped[str | None] = mapped_column(String(200), nullable=True)
    #: the last progress message of the running attempt
    progress: Mapped[str | None] = mapped_column(String(500), nullable=True)
    #: the last error (kept while a retry waits, and for failed/dead jobs)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    #: the cron slot of a scheduled recalibration (NULL for jobs posted through the API)
    schedule_slot: Mapped[dt.datetime | None] = mapped_column(UtcDateTime(), nullable=True)


class Estimate(Base):
    """One stored bias estimate (magnetometer frame, nT; docs/http.md "Result fields")."""

    __tablename__ = "estimates"
    __table_args__ = (
        Index("ix_estimates_spacecraft_id_epoch_unix", "spacecraft_id", "epoch_unix"),
        Index("ix_estimates_job_id", "job_id"),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    spacecraft_id: Mapped[int] = mapped_column(
        BigId, ForeignKey("spacecraft.id", ondelete="CASCADE")
    )
    job_id: Mapped[int | None] = mapped_column(
        BigId, ForeignKey("jobs.id", ondelete="SET NULL"), nullable=True
    )
    method: Mapped[str] = mapped_column(String(32))
    #: epoch == valid_to (the end of the data used), Unix seconds UTC
    epoch_unix: Mapped[float] = mapped_column(Double)
    valid_from_unix: Mapped[float] = mapped_column(Double)
    valid_to_unix: Mapped[float] = mapped_column(Double)
    #: [3] floats (null where not finite), nT
    bias_nT: Mapped[list[float | None]] = mapped_column(JSON)
    sigma_nT: Mapped[list[float | None]] = mapped_column(JSON)
    #: [3] booleans
    valid_axes: Mapped[list[bool]] = mapped_column(JSON)
    #: at least one valid axis: the estimate may become current and correct data
    accepted: Mapped[bool] = mapped_column(Boolean)
    #: the bias changed by more than MAGBIAS_BIAS_ALERT_SIGMA combined sigmas
    alert: Mapped[bool] = mapped_column(Boolean, default=False)
    #: what the alert compared: previous estimate id, per-axis difference in nT and sigmas
    alert_detail: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    #: EstimateResult.to_dict()
    result: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(UtcDateTime(), default=utcnow)
