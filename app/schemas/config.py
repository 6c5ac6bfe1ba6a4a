"""The spacecraft ``config`` object (interfaces.md, "Spacecraft configuration").

Validated here with pydantic for the API and the CLI; the numerical part is handed to
``calib_core.EstimationConfig.from_dict``.
"""

from __future__ import annotations

from typing import Any, Literal

from croniter import croniter
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from calib_core.config import EstimationConfig, mount_matrix

GainVector = list[int]


class OrbitGeometrySettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    gains: (
        Literal["physics", "patent-claims", "patent-description"]
        | dict[Literal["earth", "sun"], GainVector]
    ) = "physics"
    reference_mean: Literal["zero", "igrf"] = "zero"
    poly_degree: int = Field(0, ge=0, le=5)
    max_geometric_residual_nT: float = Field(50.0, gt=0)
    max_gap_s: float = Field(120.0, gt=0, description="a gap longer than this splits a stretch (s)")

    @field_validator("gains")
    @classmethod
    def _gains01(cls, v: Any) -> Any:
        if isinstance(v, dict):
            for mode, g in v.items():
                if len(g) != 3 or any(x not in (0, 1) for x in g):
                    raise ValueError(f"gains.{mode} must be three 0/1 values")
        return v


class TwostepSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    full: bool = False
    max_rate_Hz: float = Field(0.2, gt=0)
    clip_sigma: float = Field(4.0, gt=1)
    external_field: Literal["none", "ring_current"] = Field(
        "ring_current",
        description="co-estimate a uniform ring-current field along the dipole axis",
    )


class AttitudeLsSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    full: bool = False
    max_rate_Hz: float = Field(0.2, gt=0)
    clip_sigma: float = Field(4.0, gt=1)
    external_field: Literal["none", "ring_current"] = Field(
        "ring_current",
        description="co-estimate a uniform ring-current field along the dipole axis",
    )


class EstimationSettings(BaseModel):
    model_config = ConfigDict(extra="forbid")

    method: Literal["orbit_geometry", "twostep", "attitude_ls", "all"] = "orbit_geometry"
    per_mode: bool = False
    orbit_geometry: OrbitGeometrySettings = Field(default_factory=OrbitGeometrySettings)
    twostep: TwostepSettings = Field(default_factory=TwostepSettings)
    attitude_ls: AttitudeLsSettings = Field(default_factory=AttitudeLsSettings)
    max_sigma_nT: float = Field(200.0, gt=0)
    bias_prior_nT: float = Field(
        1.0e4, gt=0, description="a-priori 1-sigma bound of each bias component (nT)"
    )
    model_error_nT: float = Field(
        10.0,
        ge=0,
        description="1-sigma reference-field error added to field-model-based sigmas (nT)",
    )
    schedule: str = Field("0 2 * * *", description="cron expression (UTC) of the recalibration")
    lookback_days: float = Field(3, gt=0, le=366)
    webhook_events: list[str] = Field(
        default_factory=list,
        description="event types of this spacecraft sent to webhooks (empty: every type)",
    )

    @field_validator("webhook_events")
    @classmethod
    def _event_types(cls, v: list[str]) -> list[str]:
        from app.services.event_types import check_event_types

        return check_event_types(v)

    @field_validator("schedule")
    @classmethod
    def _cron(cls, v: str) -> str:
        if not croniter.is_valid(v):
            raise ValueError(f"schedule {v!r} is not a valid 5-field cron expression")
        return v


class SensorSettings(BaseModel):
    """The uplink export: counts = round(bias_nT * counts_per_nT); no uplink beyond the limit."""

    model_config = ConfigDict(extra="forbid")
    counts_per_nT: float | None = Field(None, gt=0, description="sensor counts per nT")
    bias_limit_nT: float | None = Field(
        None, gt=0, description="largest |bias| component an approval accepts (nT)"
    )


class SpacecraftConfig(BaseModel):
    """Per-spacecraft configuration; every key optional (defaults as in interfaces.md)."""

    model_config = ConfigDict(extra="forbid")

    mount: list[list[float]] = Field(
        default_factory=lambda: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        description="magnetometer-to-body rotation, v_body = mount @ v_mag",
    )
    sensor_range_nT: float = Field(100_000.0, gt=0)
    estimation: EstimationSettings = Field(default_factory=EstimationSettings)
    sensor: SensorSettings = Field(default_factory=SensorSettings)

    @field_validator("mount")
    @classmethod
    def _mount(cls, v: list[list[float]]) -> list[list[float]]:
        mount_matrix(v)
        return v

    @model_validator(mode="after")
    def _numerics(self) -> SpacecraftConfig:
        self.to_estimation_config()  # fail fast on anything calib_core would reject
        return self

    def to_estimation_config(self, method: str | None = None) -> EstimationConfig:
        cfg = EstimationConfig.from_dict(self.model_dump())
        return cfg.with_method(method) if method else cfg
