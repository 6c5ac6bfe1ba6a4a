"""Request and response bodies of the HTTP API (pydantic), apart from the ORM models."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from app.db.jobs_models import Job
from app.db.models import ApiKey, Pass, TleRecord
from app.db.queue import API_STATUS
from app.db.types import utcnow
from app.services.orbits import record_norad_id
from app.services.spacecraft import SpacecraftView
from app.text_rules import MAX_NAME_CHARS, NAME_PATTERN
from calib_core import unix_to_iso

EXAMPLE_TLE: Any = [
    "1 25544U 98067A   08264.51782528 -.00002182  00000-0 -11606-4 0  2927",
    "2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.72125391563537",
]
EXAMPLE_CONFIG: dict[str, Any] = {
    "mount": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    "sensor_range_nT": 100000.0,
    "estimation": {
        "method": "orbit_geometry",
        "per_mode": False,
        "orbit_geometry": {
            "gains": "physics",
            "reference_mean": "zero",
            "max_geometric_residual_nT": 50.0,
            "max_gap_s": 120.0,
        },
        "twostep": {"full": False, "max_rate_Hz": 0.2},
        "attitude_ls": {"full": False, "max_rate_Hz": 0.2, "clip_sigma": 4.0},
        "max_sigma_nT": 200.0,
        "poly_degree": 0,
        "regressors": [],
        "bias_prior_nT": 10000.0,
        "schedule": "0 2 * * *",
        "lookback_days": 3.0,
    },
}
TleLines = list[str]


def _iso(d: dt.datetime | None) -> str | None:
    if d is None:
        return None
    return d.astimezone(dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


class SpacecraftCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "name": "ISS",
                    "norad_id": 25544,
                    "tle": EXAMPLE_TLE,
                    "config": {"estimation": {"orbit_geometry": {"poly_degree": 1}}},
                }
            ]
        },
    )

    name: str = Field(min_length=1, max_length=MAX_NAME_CHARS, pattern=NAME_PATTERN)
    norad_id: int = Field(ge=1, le=999_999_999, description="NORAD catalogue number")
    tle: TleLines | None = Field(None, description="[line1, line2]")
    omm: dict[str, Any] | list[dict[str, Any]] | None = Field(
        None, description="CCSDS OMM as CelesTrak GP JSON: one object or a list"
    )
    config: dict[str, Any] | None = Field(
        None, description="spacecraft configuration (docs/http.md); defaults filled"
    )


class SpacecraftPatch(BaseModel):
    """JSON merge patch: ``name``/``norad_id`` replace, ``config`` merges (RFC 7396, ``null``
    removes a key), ``tle`` adds an element set to the history."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [{"config": {"estimation": {"per_mode": True}, "sensor_range_nT": 65000}}]
        },
    )

    name: str | None = Field(None, min_length=1, max_length=MAX_NAME_CHARS, pattern=NAME_PATTERN)
    norad_id: int | None = Field(None, ge=1, le=999_999_999)
    config: dict[str, Any] | None = None
    tle: TleLines | None = None


class SpacecraftOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": 1,
                    "name": "ISS",
                    "norad_id": 25544,
                    "config": EXAMPLE_CONFIG,
                    "tle": EXAMPLE_TLE,
                    "tle_epoch": "2008-09-20T12:25:40.104Z",
                    "created_at": "2026-03-20T08:00:00.000Z",
                    "updated_at": "2026-03-20T08:00:00.000Z",
                    "warnings": [],
                }
            ]
        }
    )

    id: int
    name: str
    norad_id: int
    config: dict[str, Any]
    tle: TleLines | None = Field(None, description="the element set with the newest epoch")
    tle_epoch: str | None = None
    created_at: str
    updated_at: str
    warnings: list[str] = Field(default_factory=list)

    @staticmethod
    def of(v: SpacecraftView) -> SpacecraftOut:
        sc, t = v.spacecraft, v.latest_tle
        return SpacecraftOut(
            id=sc.id,
            name=sc.name,
            norad_id=sc.norad_id,
            config=sc.config,
            tle=[t.line1, t.line2] if t and t.line1 and t.line2 else None,
            tle_epoch=unix_to_iso(t.epoch_unix) if t else None,
            created_at=_iso(sc.created_at) or "",
            updated_at=_iso(sc.updated_at) or "",
            warnings=v.warnings,
        )


class TleIn(BaseModel):
    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{"tle": EXAMPLE_TLE}]}
    )
    tle: TleLines | None = Field(None, description="[line1, line2]")
    omm: dict[str, Any] | list[dict[str, Any]] | None = Field(
        None, description="CCSDS OMM as CelesTrak GP JSON: one object or a list"
    )


class TleOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": 3,
                    "spacecraft_id": 1,
                    "norad_id": 25544,
                    "epoch": "2008-09-20T12:25:40.104Z",
                    "epoch_unix": 1221913540.104192,
                    "tle": EXAMPLE_TLE,
                    "created_at": "2026-03-20T08:00:00.000Z",
                    "warnings": [],
                }
            ]
        }
    )

    id: int
    spacecraft_id: int
    norad_id: int
    epoch: str
    epoch_unix: float
    kind: Literal["tle", "omm"] = Field("tle", description="how the element set was given")
    element_set_no: int | None = None
    tle: TleLines | None = Field(
        None, description="[line1, line2]; null for an OMM whose catalogue number no TLE carries"
    )
    omm: dict[str, Any] | None = Field(None, description="the OMM fields (GP JSON), if an OMM")
    created_at: str
    warnings: list[str] = Field(default_factory=list)

    @staticmethod
    def of(r: TleRecord, warnings: list[str] | None = None) -> TleOut:
        return TleOut(
            id=r.id,
            spacecraft_id=r.spacecraft_id,
            norad_id=record_norad_id(r),
            epoch=unix_to_iso(r.epoch_unix),
            epoch_unix=r.epoch_unix,
            kind="omm" if r.kind == "omm" else "tle",
            element_set_no=r.element_set_no,
            tle=[r.line1, r.line2] if r.line1 and r.line2 else None,
            omm=r.omm,
            created_at=_iso(r.created_at) or "",
            warnings=warnings or [],
        )


class PassOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": 42,
                    "spacecraft_id": 1,
                    "samples": 864000,
                    "start": "2026-03-20T00:00:00.000Z",
                    "end": "2026-03-20T23:59:59.900Z",
                    "start_unix": 1773964800.0,
                    "end_unix": 1774051199.9,
                    "modes": ["earth"],
                    "columns": ["mtq"],
                    "content_hash": "9f2c" + "0" * 60,
                    "stored_bytes": 5184000,
                    "created_at": "2026-03-21T01:00:00.000Z",
                }
            ]
        }
    )

    id: int
    spacecraft_id: int
    samples: int
    start: str
    end: str
    start_unix: float
    end_unix: float
    modes: list[str]
    columns: list[str] = Field(description="optional column groups present")
    content_hash: str
    stored_bytes: int
    created_at: str

    @staticmethod
    def of(p: Pass) -> PassOut:
        return PassOut(
            id=p.id,
            spacecraft_id=p.spacecraft_id,
            samples=p.sample_count,
            start=unix_to_iso(p.start_unix),
            end=unix_to_iso(p.end_unix),
            start_unix=p.start_unix,
            end_unix=p.end_unix,
            modes=list(p.modes),
            columns=list(p.columns),
            content_hash=p.content_hash,
            stored_bytes=p.stored_bytes,
            created_at=_iso(p.created_at) or "",
        )


Role = Literal["viewer", "operator", "admin"]


class KeyCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"name": "ops-uploader", "role": "operator"}]},
    )
    name: str = Field(min_length=1, max_length=MAX_NAME_CHARS, pattern=NAME_PATTERN)
    role: Role
    spacecraft: list[str] | None = Field(
        None, description="limit the key to these spacecraft (names); others are 404 to it"
    )


class KeyOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": 2,
                    "name": "ops-uploader",
                    "role": "operator",
                    "prefix": "mbk_Xq3v9Z",
                    "created_at": "2026-03-20T08:00:00.000Z",
                    "revoked_at": None,
                }
            ]
        }
    )
    id: int
    name: str
    role: str
    prefix: str
    created_at: str
    revoked_at: str | None
    spacecraft: list[str] | None = None

    @staticmethod
    def of(k: ApiKey) -> KeyOut:
        return KeyOut(
            id=k.id,
            name=k.name,
            role=k.role,
            prefix=k.prefix,
            created_at=_iso(k.created_at) or "",
            revoked_at=_iso(k.revoked_at),
        )


class KeyCreated(KeyOut):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": 2,
                    "name": "ops-uploader",
                    "role": "operator",
                    "prefix": "mbk_Xq3v9Z",
                    "created_at": "2026-03-20T08:00:00.000Z",
                    "revoked_at": None,
                    "key": "mbk_Xq3v9Z...",
                }
            ]
        }
    )
    key: str = Field(description="the key itself; shown once, only its hash is stored")


JobStatus = Literal["queued", "running", "succeeded", "failed"]
JobState = Literal["queued", "running", "succeeded", "failed", "dead"]
EXAMPLE_JOB: dict[str, Any] = {
    "job_id": 7,
    "kind": "estimation",
    "spacecraft_id": 1,
    "status": "succeeded",
    "state": "succeeded",
    "dead": False,
    "attempts": 1,
    "max_attempts": 3,
    "created_at": "2026-03-21T02:00:00.012Z",
    "started_at": "2026-03-21T02:00:00.530Z",
    "finished_at": "2026-03-21T02:00:04.102Z",
    "duration_s": 3.572,
    "progress": "done",
    "trigger": "api",
    "params": {"method": "orbit_geometry", "from": "2026-03-18T02:00:00.000Z"},
    "result": {"method": "orbit_geometry", "bias_nT": [999.9, -803.3, 600.3], "estimate_id": 12},
}
EXAMPLE_DEAD_JOB: dict[str, Any] = {
    "job_id": 8,
    "status": "failed",
    "state": "dead",
    "dead": True,
    "attempts": 3,
    "max_attempts": 3,
    "error": "ValueError: stored pass 4 is unreadable",
}


class JobOut(BaseModel):
    """A job as the API shows it. ``duration_s``, ``next_attempt_at``, ``error`` and ``result``
    are present only where they apply (the routes answer with ``exclude_unset``)."""

    model_config = ConfigDict(json_schema_extra={"examples": [EXAMPLE_JOB, EXAMPLE_DEAD_JOB]})

    job_id: int
    kind: str
    spacecraft_id: int | None
    status: JobStatus = Field(description="the API state; a dead job is failed")
    state: JobState = Field(description="the queue's own state")
    dead: bool = Field(description="failed after its last retry")
    attempts: int
    max_attempts: int
    created_at: str
    started_at: str | None
    finished_at: str | None
    heartbeat_at: str | None
    worker_id: str | None = Field(description="the worker running it (running jobs only)")
    progress: str | None
    trigger: str | None = Field(description="api or schedule")
    schedule_slot: str | None = Field(description="the cron slot of a scheduled job")
    params: dict[str, Any] = Field(description="the task's arguments, without the config")
    config: dict[str, Any] | None = Field(description="the configuration snapshot it runs with")
    duration_s: float | None = Field(None, description="of the current or last attempt")
    next_attempt_at: str | None = Field(None, description="a queued job waiting for a retry")
    error: str | None = Field(None, description="why it failed (or why the retry waits)")
    result: dict[str, Any] | None = Field(None, description="of a succeeded job")

    @staticmethod
    def of(job: Job) -> JobOut:
        params = job.params or {}
        out: dict[str, Any] = {
            "job_id": job.id,
            "kind": job.kind,
            "spacecraft_id": job.spacecraft_id,
            "status": API_STATUS[job.status],
            "state": job.status,
            "dead": job.status == "dead",
            "attempts": job.attempts,
            "max_attempts": job.max_attempts,
            "created_at": _iso(job.created_at),
            "started_at": _iso(job.started_at),
            "finished_at": _iso(job.finished_at),
            "heartbeat_at": _iso(job.heartbeat_at),
            "worker_id": job.worker_id if job.status == "running" else None,
            "progress": job.progress,
            "trigger": params.get("trigger"),
            "schedule_slot": _iso(job.schedule_slot),
            "params": {k: v for k, v in params.items() if k != "config"},
            "config": params.get("config"),
        }
        if job.started_at is not None:
            end = job.finished_at or (utcnow() if job.status == "running" else None)
            out["duration_s"] = (
                None if end is None else round((end - job.started_at).total_seconds(), 3)
            )
        if job.status == "queued" and job.attempts > 0:
            out["next_attempt_at"] = _iso(job.scheduled_at)
        if job.error is not None and job.status != "succeeded":
            out["error"] = job.error
        if job.status == "succeeded":
            out["result"] = job.result
        return JobOut(**out)


Vector = list[float | None]
ValidAxes = list[bool]
EXAMPLE_EPOCH = "2026-03-21T00:00:00.000Z"
EXAMPLE_AXIS_SOURCE: dict[str, Any] = {
    "estimate_id": 12,
    "epoch": EXAMPLE_EPOCH,
    "method": "orbit_geometry",
}


class AxisSource(BaseModel):
    """The estimate that determines one axis of the current bias."""

    estimate_id: int
    epoch: str
    method: str


class CurrentBias(BaseModel):
    """The latest accepted estimate's result fields (docs/http.md "Result fields", and any
    further field the estimator stores), with ``bias_nT``, ``sigma_nT`` and ``valid_axes``
    composed per axis and ``axis_sources`` naming the estimate of each axis."""

    model_config = ConfigDict(
        extra="allow",
        json_schema_extra={
            "examples": [
                {
                    "estimate_id": 12,
                    "job_id": 7,
                    "method": "orbit_geometry",
                    "bias_nT": [999.9, -803.3, 600.3],
                    "sigma_nT": [0.2, 0.8, 0.3],
                    "valid_axes": [True, True, True],
                    "axis_sources": [EXAMPLE_AXIS_SOURCE] * 3,
                    "epoch": EXAMPLE_EPOCH,
                    "valid_from": "2026-03-20T00:00:00.000Z",
                    "valid_to": EXAMPLE_EPOCH,
                }
            ]
        },
    )

    method: str
    bias_nT: Vector = Field(description="[3], magnetometer frame; null where not finite")
    sigma_nT: Vector
    valid_axes: ValidAxes
    axis_sources: list[AxisSource | None] = Field(
        description="per axis; null: no accepted estimate determines it (information only)"
    )
    geometric_residual_nT: Vector | None
    per_mode: dict[str, Any] | None
    epoch: str
    valid_from: str
    valid_to: str
    poly: dict[str, Any] | None
    samples_used: int
    samples_rejected: int
    windows: int
    residual_rms_nT: float | None
    config: dict[str, Any]
    estimate_id: int
    job_id: int | None
    alert: bool
    spacecraft_id: int


class HistoryRow(BaseModel):
    """One stored estimate of the bias history."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": 12,
                    "job_id": 7,
                    "method": "orbit_geometry",
                    "epoch": EXAMPLE_EPOCH,
                    "valid_from": "2026-03-20T00:00:00.000Z",
                    "valid_to": EXAMPLE_EPOCH,
                    "epoch_unix": 1774051200.0,
                    "bias_nT": [999.9, -803.3, 600.3],
                    "sigma_nT": [0.2, 0.8, 0.3],
                    "valid_axes": [True, True, True],
                    "accepted": True,
                    "alert": False,
                    "alert_detail": None,
                    "created_at": "2026-03-21T02:00:04.100Z",
                }
            ]
        }
    )

    id: int
    job_id: int | None
    method: str
    epoch: str
    valid_from: str
    valid_to: str
    epoch_unix: float
    bias_nT: Vector
    sigma_nT: Vector
    valid_axes: ValidAxes
    accepted: bool = Field(description="at least one valid axis: it may become current")
    alert: bool = Field(description="the bias changed by more than MAGBIAS_BIAS_ALERT_SIGMA")
    alert_detail: dict[str, Any] | None = Field(description="what the alert compared")
    created_at: str
