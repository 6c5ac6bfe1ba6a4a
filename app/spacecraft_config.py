"""The spacecraft ``config`` object (docs/configuration.md, "Spacecraft configuration").

The numerical keys are calib_core's schema (``calib_core.SpacecraftSettings``); the service adds
the recalibration schedule to the ``estimation`` object. The API and the CLI validate through
:class:`SpacecraftConfig`, so an error names the field (``config.estimation.<key>``).
"""

from __future__ import annotations

from croniter import croniter
from pydantic import Field, field_validator

from calib_core import EstimationConfig, EstimationSettings, SpacecraftSettings


class ServiceEstimationSettings(EstimationSettings):
    """The ``estimation`` object: the estimators' keys and the recalibration schedule."""

    schedule: str = Field("0 2 * * *", description="cron expression (UTC) of the recalibration")
    lookback_days: float = Field(3, gt=0, le=366)

    @field_validator("schedule")
    @classmethod
    def _cron(cls, v: str) -> str:
        if not croniter.is_valid(v):
            raise ValueError(f"schedule {v!r} is not a valid 5-field cron expression")
        return v


class SpacecraftConfig(SpacecraftSettings):
    """Per-spacecraft configuration; every key optional (defaults in docs/configuration.md)."""

    estimation: ServiceEstimationSettings = Field(default_factory=ServiceEstimationSettings)

    def to_estimation_config(self, method: str | None = None) -> EstimationConfig:
        cfg = EstimationConfig.from_dict(self.model_dump())
        return cfg.with_method(method) if method else cfg
