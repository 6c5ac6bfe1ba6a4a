"""Storage layer: ORM models, engines and sessions, the job queue, Alembic migrations.

Importing the package registers every table on ``Base.metadata``; the models are gathered here.
"""

from app.db.base import Base
from app.db.jobs_models import JOB_STATES, Estimate, Job
from app.db.models import ApiKey, Pass, PassData, Spacecraft, TleRecord
from app.db.types import UtcDateTime, utcnow

__all__ = [
    "JOB_STATES",
    "ApiKey",
    "Base",
    "Estimate",
    "Job",
    "Pass",
    "PassData",
    "Spacecraft",
    "TleRecord",
    "UtcDateTime",
    "utcnow",
]
