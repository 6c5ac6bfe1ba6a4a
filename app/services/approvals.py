"""Approving a bias estimate for uplink, rendering the uplink, recording that it was sent.

An approval is refused (422 ``approval-refused``, every reason listed in ``errors``) when an
axis of the estimate is not valid (an uplink sets all three components, and an invalid axis
is never applied), when a sigma exceeds the spacecraft's ``estimation.max_sigma_nT``, or when
a component's magnitude exceeds ``sensor.bias_limit_nT``. An estimate already approved, or an
approval already uplinked, is a conflict (409).

Counts: ``counts = round(bias_nT * counts_per_nT)`` with ``sensor.counts_per_nT``, rounding
**half away from zero** (2.5 -> 3, -2.5 -> -3) of the float64 product; without
``counts_per_nT`` the counts are null.

The bias on board (``onboard.onboard_at``): the telemetry's ``ob_*`` at the instant asked, or
the latest recorded uplink effective by then; the residual is the total minus the on-board
bias.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.jobs_models import Estimate
from app.db.oploop_models import BiasApproval
from app.db.types import utcnow
from app.errors import ConflictError, InvalidInputError, NotFoundError
from app.spacecraft_config import SpacecraftConfig
from calib_core import unix_to_iso

from . import events
from . import onboard as ob_svc
from . import spacecraft as sc_svc
from .auth import Principal

AXES = ("x", "y", "z")
ROUNDING = "half away from zero"


class ApprovalRefusedError(InvalidInputError):
    slug = "approval-refused"
    title = "Approval refused"


def round_half_away(x: float) -> int:
    """Round to the nearest integer, halves away from zero (Python's round is half-even)."""
    return int(math.copysign(math.floor(abs(x) + 0.5), x))


def to_counts(bias_nT: Sequence[float], counts_per_nT: float | None) -> list[int] | None:
    if counts_per_nT is None:
        return None
    return [round_half_away(b * counts_per_nT) for b in bias_nT]


def refusals(e: Estimate, cfg: SpacecraftConfig) -> list[dict[str, Any]]:
    """Why this estimate cannot be approved (empty: it can)."""
    out: list[dict[str, Any]] = []
    limit = cfg.sensor.bias_limit_nT
    max_sigma = cfg.estimation.max_sigma_nT
    for i, axis in enumerate(AXES):
        b, s = e.bias_nT[i], e.sigma_nT[i]
        field = f"estimate.bias_nT.{axis}"
        if not e.valid_axes[i] or b is None or not math.isfinite(b):
            out.append({"field": field, "message": f"axis {axis} is not valid"})
            continue
        if s is None or not math.isfinite(s) or s > max_sigma:
            out.append(
                {
                    "field": f"estimate.sigma_nT.{axis}",
                    "message": f"sigma {s} nT exceeds estimation.max_sigma_nT = {max_sigma} nT",
                }
            )
        if limit is not None and abs(b) > limit:
            out.append(
                {
                    "field": field,
                    "message": f"|{b:.3f}| nT exceeds sensor.bias_limit_nT = {limit} nT",
                }
            )
    return out


def _config(session: Session, spacecraft_id: int) -> SpacecraftConfig:
    return SpacecraftConfig.model_validate(sc_svc.get(session, spacecraft_id).config)


def check(session: Session, spacecraft_id: int, estimate_id: int) -> list[dict[str, Any]]:
    """The refusals an approval of this estimate would meet (the dashboard shows them)."""
    cfg = _config(session, spacecraft_id)
    return refusals(_estimate(session, spacecraft_id, estimate_id), cfg)


def _estimate(session: Session, spacecraft_id: int, estimate_id: int) -> Estimate:
    e = session.get(Estimate, estimate_id)
    if e is None or e.spacecraft_id != spacecraft_id:
        raise NotFoundError(f"estimate {estimate_id} of spacecraft {spacecraft_id} not found")
    return e


def approve(
    session: Session, spacecraft_id: int, estimate_id: int, principal: Principal
) -> BiasApproval:
    """Approve an estimate (committed, with the ``approval.created`` event)."""
    cfg = _config(session, spacecraft_id)
    e = _estimate(session, spacecraft_id, estimate_id)
    reasons = refusals(e, cfg)
    if reasons:
        detail = "; ".join(r["message"] for r in reasons)
        raise ApprovalRefusedError(
            f"estimate {estimate_id} cannot be approved: {detail}", errors=reasons
        )
    dup = session.execute(
        select(BiasApproval.id).where(BiasApproval.estimate_id == estimate_id)
    ).scalar()
    if dup is not None:
        raise ConflictError(
            f"estimate {estimate_id} is already approved (approval {dup})",
            extra={"approval_id": dup},
        )
    # refusals() passed: every component and sigma is a finite number
    bias = [float(b or 0.0) for b in e.bias_nT]
    cpn = cfg.sensor.counts_per_nT
    ap = BiasApproval(
        spacecraft_id=spacecraft_id,
        estimate_id=estimate_id,
        bias_nT=bias,
        sigma_nT=[float(s or 0.0) for s in e.sigma_nT],
        counts=to_counts(bias, cpn),
        counts_per_nT=cpn,
        approved_by_key_id=principal.key_id,
        approved_by=principal.name,
        approved_at=utcnow(),
    )
    session.add(ap)
    session.flush()
    events.emit(
        session,
        "approval.created",
        {
            "approval_id": ap.id,
            "estimate_id": estimate_id,
            "bias_nT": bias,
            "counts": ap.counts,
            "approved_by": principal.name,
        },
        spacecraft_id=spacecraft_id,
    )
    session.commit()
    return ap


def get(session: Session, spacecraft_id: int, approval_id: int) -> BiasApproval:
    ap = session.get(BiasApproval, approval_id)
    if ap is None or ap.spacecraft_id != spacecraft_id:
        raise NotFoundError(f"approval {approval_id} of spacecraft {spacecraft_id} not found")
    return ap


def list_for(session: Session, spacecraft_id: int) -> list[BiasApproval]:
    sc_svc.get(session, spacecraft_id)
    q = select(BiasApproval).where(BiasApproval.spacecraft_id == spacecraft_id)
    return list(session.execute(q.order_by(BiasApproval.id.desc())).scalars())


def latest(session: Session, spacecraft_id: int) -> BiasApproval:
    rows = list_for(session, spacecraft_id)
    if not rows:
        raise NotFoundError(f"spacecraft {spacecraft_id} has no approved bias")
    return rows[0]


def record_uplink(
    session: Session,
    spacecraft_id: int,
    approval_id: int,
    *,
    effective_unix: float,
    principal: Principal,
    note: str | None = None,
) -> BiasApproval:
    """Mark an approval uplinked, taking effect on board at ``effective_unix`` (committed,
    with the ``uplink.recorded`` event)."""
    ap = get(session, spacecraft_id, approval_id)
    if ap.uplinked_at is not None:
        raise ConflictError(
            f"approval {approval_id} was already recorded as uplinked "
            f"(effective {unix_to_iso(ap.effective_unix or 0.0)})"
        )
    ap.uplinked_at = utcnow()
    ap.uplinked_by_key_id = principal.key_id
    ap.uplinked_by = principal.name
    ap.effective_unix = float(effective_unix)
    ap.note = note
    session.flush()
    events.emit(
        session,
        "uplink.recorded",
        {
            "approval_id": ap.id,
            "estimate_id": ap.estimate_id,
            "bias_nT": ap.bias_nT,
            "effective": unix_to_iso(ap.effective_unix),
            "uplinked_by": principal.name,
        },
        spacecraft_id=spacecraft_id,
    )
    session.commit()
    return ap


def _iso(d: Any) -> str | None:
    return None if d is None else unix_to_iso(d.timestamp())


def view(session: Session, ap: BiasApproval) -> dict[str, Any]:
    """An approval as answered by the API."""
    return {
        "id": ap.id,
        "spacecraft_id": ap.spacecraft_id,
        "estimate_id": ap.estimate_id,
        "bias_nT": ap.bias_nT,
        "sigma_nT": ap.sigma_nT,
        "counts": ap.counts,
        "counts_per_nT": ap.counts_per_nT,
        "rounding": ROUNDING,
        "approved_by": {"key_id": ap.approved_by_key_id, "name": ap.approved_by},
        "approved_at": _iso(ap.approved_at),
        "uplinked": ap.uplinked_at is not None,
        "uplinked_at": _iso(ap.uplinked_at),
        "uplinked_by": (
            None
            if ap.uplinked_at is None
            else {"key_id": ap.uplinked_by_key_id, "name": ap.uplinked_by}
        ),
        "effective": None if ap.effective_unix is None else unix_to_iso(ap.effective_unix),
        "note": ap.note,
    }


def uplink_view(session: Session, ap: BiasApproval) -> dict[str, Any]:
    """The uplink: the approved (total) bias in nT and counts, the estimate it came from, the
    bias on board before it (recorded uplinks) and the residual it removes."""
    e = session.get(Estimate, ap.estimate_id)
    assert e is not None  # the foreign key restricts deletion
    t = ap.effective_unix if ap.effective_unix is not None else utcnow().timestamp()
    onboard, source = ob_svc.onboard_at(session, ap.spacecraft_id, t, exclude_id=ap.id)
    residual = [b - o for b, o in zip(ap.bias_nT, onboard, strict=True)]
    return {
        **view(session, ap),
        "approval_id": ap.id,
        "estimate": {
            "id": e.id,
            "job_id": e.job_id,
            "method": e.method,
            "epoch": unix_to_iso(e.epoch_unix),
            "valid_from": unix_to_iso(e.valid_from_unix),
            "valid_to": unix_to_iso(e.valid_to_unix),
            "valid_axes": e.valid_axes,
        },
        "onboard_before_nT": onboard,
        "onboard_source": source,
        "residual_nT": residual,
        "residual_counts": to_counts(residual, ap.counts_per_nT),
    }


UPLINK_CSV_COLUMNS = (
    "approval_id",
    "estimate_id",
    "method",
    "epoch",
    "axis",
    "bias_nT",
    "sigma_nT",
    "counts",
    "counts_per_nT",
    "rounding",
    "onboard_before_nT",
    "residual_nT",
    "approved_by",
    "approved_at",
    "effective",
)


def uplink_csv(u: dict[str, Any]) -> bytes:
    """One row per axis."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(UPLINK_CSV_COLUMNS)
    for i, axis in enumerate(AXES):
        w.writerow(
            [
                u["approval_id"],
                u["estimate"]["id"],
                u["estimate"]["method"],
                u["estimate"]["epoch"],
                axis,
                repr(u["bias_nT"][i]),
                repr(u["sigma_nT"][i]),
                "" if u["counts"] is None else u["counts"][i],
                "" if u["counts_per_nT"] is None else repr(u["counts_per_nT"]),
                u["rounding"],
                repr(u["onboard_before_nT"][i]),
                repr(u["residual_nT"][i]),
                u["approved_by"]["name"],
                u["approved_at"],
                u["effective"] or "",
            ]
        )
    return buf.getvalue().encode()
