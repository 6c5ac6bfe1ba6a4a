"""The spacecraft ``config`` object (docs/configuration.md, "Spacecraft configuration").

The numerical keys are calib_core's schema (``calib_core.SpacecraftSettings``); the service adds
the recalibration schedule to the ``estimation`` object. The API and the CLI validate through
:class:`SpacecraftConfig`, so an error names the field (``config.estimation.<key>``).
"""

from __future__ import annotations

from croniter import croniter
from pydantic import BaseModel, ConfigDict, Field, field_validator

from app.event_types import check_event_types
from calib_core import EstimationConfig, EstimationSettings, SpacecraftSettings


class ServiceEstimationSettings(EstimationSettings):
    """The ``estimation`` object: the estimators' keys and the recalibration schedule."""

    schedule: str = Field("0 2 * * *", description="cron expression (UTC) of the recalibration")
    lookback_days: float = Field(3, gt=0, le=366)
    webhook_events: list[str] = Field(
        default_factory=list,
        description="event types of this spacecraft sent to webhooks (empty: every type)",
    )

    @field_validator("webhook_events")
    @classmethod
    def _event_types(cls, v: list[str]) -> list[str]:
        return check_event_types(v)

    @field_validator("schedule")
    @classmethod
    def _cron(cls, v: str) -> str:
        if not croniter.is_valid(v):
            raise ValueError(f"schedule {v!r} is not a valid 5-field cron expression")
        return v


class UplinkSensorSettings(BaseModel):
    """The ``sensor`` object, for the uplink export: counts = round(bias_nT * counts_per_nT)
    (half away from zero); no approval beyond ``bias_limit_nT``."""

    model_config = ConfigDict(extra="forbid")
    counts_per_nT: float | None = Field(None, gt=0, description="sensor counts per nT")
    bias_limit_nT: float | None = Field(
        None, gt=0, description="largest |bias| component an approval accepts (nT)"
    )


class SpacecraftConfig(SpacecraftSettings):
    """Per-spacecraft configuration; every key optional (defaults in docs/configuration.md)."""

    estimation: ServiceEstimationSettings = Field(default_factory=ServiceEstimationSettings)
    sensor: UplinkSensorSettings = Field(default_factory=UplinkSensorSettings)

    def to_estimation_config(self, method: str | None = None) -> EstimationConfig:
        cfg = EstimationConfig.from_dict(self.model_dump())
        return cfg.with_method(method) if method else cfg
