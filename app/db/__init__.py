"""Storage layer: ORM models, engines and sessions, the job queue, Alembic migrations.

Importing the package registers every table on ``Base.metadata``; the models are gathered here.
"""

from app.db.base import Base
from app.db.current_models import CURRENT_SLOTS, CurrentBiasSlot
from app.db.ephemeris_models import EphemerisRecord
from app.db.indices_models import GeomagneticIndexValue
from app.db.jobs_models import JOB_STATES, Estimate, Job
from app.db.models import ApiKey, Pass, PassData, Spacecraft, TleRecord
from app.db.oploop_models import (
    AuditEntry,
    BiasApproval,
    Event,
    KeySpacecraft,
    Webhook,
    WebhookDelivery,
)
from app.db.summary_models import PassSummary
from app.db.types import UtcDateTime, utcnow

__all__ = [
    "CURRENT_SLOTS",
    "JOB_STATES",
    "ApiKey",
    "AuditEntry",
    "Base",
    "BiasApproval",
    "CurrentBiasSlot",
    "EphemerisRecord",
    "Estimate",
    "Event",
    "GeomagneticIndexValue",
    "Job",
    "KeySpacecraft",
    "Pass",
    "PassData",
    "PassSummary",
    "Spacecraft",
    "TleRecord",
    "UtcDateTime",
    "Webhook",
    "WebhookDelivery",
    "utcnow",
]
