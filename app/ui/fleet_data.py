"""The fleet page's data for many spacecraft in a constant number of queries (each narrow: only
the columns shown), whatever the number of spacecraft and the length of their histories."""

from __future__ import annotations

from collections.abc import Collection
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db.jobs_models import Estimate, Job
from app.db.models import Pass, Spacecraft
from app.services import current


def latest_estimates(session: Session, ids: Collection[int]) -> dict[int, Any]:
    """Per spacecraft, (epoch_unix, accepted) of its latest estimate, accepted or not (one
    query; a correlated subquery walks the (spacecraft_id, epoch_unix) index)."""
    if not ids:
        return {}
    top = (
        select(Estimate.id)
        .where(Estimate.spacecraft_id == Spacecraft.id)
        .order_by(Estimate.epoch_unix.desc(), Estimate.id.desc())
        .limit(1)
        .correlate(Spacecraft)
        .scalar_subquery()
    )
    rows = session.execute(
        select(Spacecraft.id.label("spacecraft_id"), Estimate.epoch_unix, Estimate.accepted)
        .join(Estimate, Estimate.id == top)
        .where(Spacecraft.id.in_(list(ids)))
    ).all()
    return {int(r.spacecraft_id): r for r in rows}


def latest_job_status(session: Session, ids: Collection[int]) -> dict[int, str]:
    """Per spacecraft, the status of its newest job (one query)."""
    if not ids:
        return {}
    newest = (
        select(func.max(Job.id).label("id"))
        .where(Job.spacecraft_id.in_(list(ids)))
        .group_by(Job.spacecraft_id)
        .subquery()
    )
    rows = session.execute(
        select(Job.spacecraft_id, Job.status).join(newest, newest.c.id == Job.id)
    ).all()
    return {int(r.spacecraft_id or 0): str(r.status) for r in rows}


def pass_stats(session: Session, ids: Collection[int]) -> dict[int, tuple[int, float]]:
    """Per spacecraft with passes, (number of passes, end of the newest, Unix s) (one query)."""
    if not ids:
        return {}
    rows = session.execute(
        select(Pass.spacecraft_id, func.count(Pass.id), func.max(Pass.end_unix))
        .where(Pass.spacecraft_id.in_(list(ids)))
        .group_by(Pass.spacecraft_id)
    ).all()
    return {int(sc): (int(n), float(end)) for sc, n, end in rows}


def current_biases(session: Session, ids: Collection[int]) -> dict[int, dict[str, Any]]:
    """Per spacecraft with an accepted estimate, its current-bias document (one query)."""
    return current.read_many(session, ids) if ids else {}
