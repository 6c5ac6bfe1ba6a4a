"""Request and response bodies of the HTTP API (pydantic), apart from the ORM models."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from app.db.models import ApiKey, Pass, TleRecord
from app.services.spacecraft import SpacecraftView
from calib_core import parse_tle, unix_to_iso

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

    name: str = Field(min_length=1, max_length=200)
    norad_id: int = Field(ge=1, le=999_999_999, description="NORAD catalogue number")
    tle: TleLines | None = Field(None, description="[line1, line2]")
    config: dict[str, Any] | None = Field(
        None, description="spacecraft configuration (interfaces.md); defaults filled"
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

    name: str | None = Field(None, min_length=1, max_length=200)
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
            tle=[t.line1, t.line2] if t else None,
            tle_epoch=unix_to_iso(t.epoch_unix) if t else None,
            created_at=_iso(sc.created_at) or "",
            updated_at=_iso(sc.updated_at) or "",
            warnings=v.warnings,
        )


class TleIn(BaseModel):
    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{"tle": EXAMPLE_TLE}]}
    )
    tle: TleLines = Field(description="[line1, line2]")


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
    tle: TleLines
    created_at: str
    warnings: list[str] = Field(default_factory=list)

    @staticmethod
    def of(r: TleRecord, warnings: list[str] | None = None) -> TleOut:
        return TleOut(
            id=r.id,
            spacecraft_id=r.spacecraft_id,
            norad_id=parse_tle(r.line1, r.line2).norad_id,
            epoch=unix_to_iso(r.epoch_unix),
            epoch_unix=r.epoch_unix,
            tle=[r.line1, r.line2],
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
    name: str = Field(min_length=1, max_length=200)
    role: Role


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
