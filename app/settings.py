"""Service settings: every ``MAGBIAS_*`` environment variable (see README, "Configuration")."""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="MAGBIAS_", extra="ignore")

    database_url: str = Field(
        "sqlite:///./magbias.db",
        description="SQLAlchemy URL; sqlite:///path or postgresql+psycopg://user@host/db",
    )
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)
    max_upload_bytes: int = Field(512 * 1024 * 1024, gt=0, description="413 above this")
    upload_memory_bytes: int | None = Field(
        None,
        gt=0,
        description="budget of concurrent upload memory per process (503 beyond it); "
        "default 2 GiB or half the memory, whichever is less",
    )
    max_pass_samples: int = Field(10_000_000, gt=0, description="413 above this many rows")
    sensor_range_nT: float = Field(100_000.0, gt=0, description="default |B| limit of a sample")
    quaternion_norm_tolerance: float = Field(1e-3, gt=0)
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = "INFO"
    log_json: bool = True
    demo: bool = Field(True, description="seed a demo spacecraft into an empty database")
    # jobs
    worker_poll_s: float = Field(1.0, gt=0)
    job_lease_s: float = Field(60.0, gt=0)
    job_heartbeat_s: float = Field(10.0, gt=0)
    job_max_attempts: int = Field(3, ge=1)
    job_retry_base_s: float = Field(10.0, ge=0)
    job_retry_max_s: float = Field(3600.0, ge=0, description="cap of the retry backoff")
    worker_shutdown_grace_s: float = Field(
        30.0, ge=0, description="on SIGTERM, time to finish the current job before releasing it"
    )
    worker_blas_threads: int = Field(
        1, ge=1, description="BLAS/OpenMP threads of each worker process (threadpoolctl)"
    )
    scheduler_poll_s: float = Field(30.0, gt=0)
    # per-key rate limits ("limits" notation, e.g. "120/minute"; empty: no limit)
    upload_rate_limit: str = Field("120/minute", description="pass uploads per key")
    estimation_rate_limit: str = Field("30/minute", description="estimation requests per key")
    db_ping_idle_s: float = Field(
        1.0,
        ge=0,
        le=3600,
        description="PostgreSQL: a pooled connection idle longer than this (seconds) is pinged "
        "before use and replaced when the server dropped it (0: ping at every use)",
    )
    auth_cache_s: float = Field(
        0.0,
        ge=0,
        le=60,
        description="seconds a server process keeps a key it has read (0: read at every "
        "request); a key revoked by another process stops working here within this time",
    )
    # dashboard sessions
    ui_session_ttl_s: float = Field(8 * 3600.0, gt=0, description="a session's longest life")
    ui_session_idle_s: float = Field(1800.0, gt=0, description="idle time that ends a session")
    # alerts
    bias_alert_sigma: float = Field(5.0, gt=0, description="flag a bias change above k sigma")
    # checks for the test suite
    sqlite_strict_writes: bool = Field(
        False,
        description="SQLite: fail a write after a read in a deferred transaction (app.db.session)"
        " instead of letting it succeed while nothing else writes",
    )

    @field_validator("upload_rate_limit", "estimation_rate_limit")
    @classmethod
    def _rate(cls, v: str) -> str:
        from limits import parse_many

        v = v.strip()
        if v:
            parse_many(v)  # ValueError names the bad part
        return v

    @field_validator("database_url")
    @classmethod
    def _url(cls, v: str) -> str:
        if v.startswith("postgresql://"):
            v = "postgresql+psycopg://" + v[len("postgresql://") :]
        if not (v.startswith("sqlite") or v.startswith("postgresql+")):
            raise ValueError("MAGBIAS_DATABASE_URL must be a sqlite:// or postgresql:// URL")
        return v

    @model_validator(mode="after")
    def _job_timing(self) -> Settings:
        if not self.job_heartbeat_s < self.job_lease_s:
            raise ValueError(
                f"MAGBIAS_JOB_HEARTBEAT_S ({self.job_heartbeat_s:g}) must be less than "
                f"MAGBIAS_JOB_LEASE_S ({self.job_lease_s:g}): the lease would expire between "
                "heartbeats"
            )
        if self.job_retry_base_s > self.job_retry_max_s:
            raise ValueError(
                f"MAGBIAS_JOB_RETRY_BASE_S ({self.job_retry_base_s:g}) must not exceed "
                f"MAGBIAS_JOB_RETRY_MAX_S ({self.job_retry_max_s:g}), the cap of the backoff"
            )
        return self


@lru_cache
def get_settings() -> Settings:
    return Settings()
