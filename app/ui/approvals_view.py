"""The spacecraft page's approval section: recent estimates with the checks' outcome, the
approvals with their uplink view, and the bias on board now with where it comes from."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.jobs_models import Estimate
from app.db.types import utcnow
from app.services import approvals as ap_svc
from app.services import onboard as ob_svc
from app.services import spacecraft as sc_svc
from app.spacecraft_config import SpacecraftConfig
from calib_core import unix_to_iso

from .views import fmt_time

#: estimates offered for approval on the spacecraft page
APPROVAL_ESTIMATES = 8


@dataclass
class EstimateChoice:
    id: int
    method: str
    epoch: str
    bias_nT: list[float | None]
    accepted: bool
    refusals: list[dict[str, Any]]
    approval_id: int | None


def operator_view(session: Session, spacecraft_id: int) -> dict[str, Any]:
    """The spacecraft page's approval section: recent estimates with the checks' outcome
    (``approvals.check``), the approvals with their uplink view (total, on board, residual),
    and where the on-board bias comes from."""
    sc_cfg = SpacecraftConfig.model_validate(sc_svc.get(session, spacecraft_id).config or {})
    approved = {a.estimate_id: a.id for a in ap_svc.list_for(session, spacecraft_id)}
    rows = session.execute(
        select(Estimate)
        .where(Estimate.spacecraft_id == spacecraft_id)
        .order_by(Estimate.epoch_unix.desc(), Estimate.id.desc())
        .limit(APPROVAL_ESTIMATES)
    ).scalars()
    choices = [
        EstimateChoice(
            id=e.id,
            method=e.method,
            epoch=fmt_time(e.epoch_unix),
            bias_nT=list(e.bias_nT),
            accepted=bool(e.accepted),
            refusals=ap_svc.refusals(e, sc_cfg),
            approval_id=approved.get(e.id),
        )
        for e in rows
    ]
    uplinks = [ap_svc.uplink_view(session, a) for a in ap_svc.list_for(session, spacecraft_id)]
    now = utcnow().timestamp()
    onboard, source = ob_svc.onboard_at(session, spacecraft_id, now)
    return {
        "choices": choices,
        "uplinks": uplinks,
        "onboard_now": onboard,
        "onboard_source": source,
        "now_iso": unix_to_iso(now),
    }
