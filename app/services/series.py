"""Decimated series (``GET /spacecraft/{id}/series``): per time bucket the sample count and,
per magnetometer axis, min, max, mean and rms of the raw field, the corrected field, or the
residual corrected - IGRF-14 (magnetometer frame, nT).

[from, to] is cut into ``buckets`` equal buckets (the last one closed). A pass is answered from
its stored summary tiles (app.services.summaries, the coarsest tile width not wider than a
bucket) where they give exactly what its samples give (app.services.series_tiles); otherwise
its decoded columns are reduced with ``np.add/minimum/maximum.reduceat`` over the runs of
samples of each bucket (the times are increasing); no sample becomes a Python object. A bucket
without samples is a gap: count 0 and null statistics. The residual needs the measured
attitude (qw..qz) in every pass of the range and an ephemeris (x..vz columns or a TLE); it is
always computed from the samples.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Literal

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from app.db.models import Pass
from app.errors import InvalidInputError
from calib_core import EstimationInputError, reference_field_mag_nT, unix_to_iso

from . import corrected as corr_svc
from . import ephemerides as eph_svc
from . import spacecraft as sc_svc
from . import summaries
from .series_tiles import Accumulator, fill

Quantity = Literal["raw", "corrected", "residual"]
QUANTITIES = ("raw", "corrected", "residual")
MAX_BUCKETS = 10_000


def _bad(field: str, message: str) -> InvalidInputError:
    return InvalidInputError(
        f"query parameter '{field}': {message}",
        errors=[{"field": f"query.{field}", "message": message}],
    )


def _range(
    session: Session, spacecraft_id: int, from_unix: float | None, to_unix: float | None
) -> tuple[float, float]:
    """[from, to], defaulting to the span of the stored passes."""
    if from_unix is None or to_unix is None:
        first, last = session.execute(
            select(func.min(Pass.start_unix), func.max(Pass.end_unix)).where(
                Pass.spacecraft_id == spacecraft_id
            )
        ).one()
        if first is None:
            raise _bad("from", "the spacecraft has no passes: give 'from' and 'to'")
        from_unix = float(first) if from_unix is None else from_unix
        to_unix = float(last) if to_unix is None else to_unix
    if not to_unix > from_unix:
        raise _bad("to", "must be after 'from'")
    return float(from_unix), float(to_unix)


def _check_residual(session: Session, plan: corr_svc.CorrectionPlan) -> None:
    ids = [pid for pid, _, _ in plan.passes]
    if not ids:
        return
    cols = dict(session.execute(select(Pass.id, Pass.columns).where(Pass.id.in_(ids))).all())
    lacking = [pid for pid in ids if "quaternion" not in (cols.get(pid) or [])]
    if lacking:
        raise _bad(
            "quantity",
            f"residual needs the attitude quaternions qw..qz in every pass; passes {lacking} "
            "have none",
        )
    no_eph = [pid for pid in ids if "ephemeris" not in (cols.get(pid) or [])]
    sc_id = plan.spacecraft_id
    if no_eph and not sc_svc.tles(session, sc_id) and not eph_svc.list_records(session, sc_id)[1]:
        raise _bad(
            "quantity",
            f"residual needs an ephemeris: passes {no_eph} have no x..vz and the spacecraft "
            "has no TLE and no OEM",
        )


def series(
    session: Session,
    factory: sessionmaker[Session],
    spacecraft_id: int,
    quantity: str,
    from_unix: float | None,
    to_unix: float | None,
    buckets: int,
    *,
    use_summaries: bool = True,
) -> dict[str, Any]:
    """The decimated series; ``use_summaries`` False computes every pass from its samples
    (the stored summaries give the same result where they are used, app.services.series_tiles).
    """
    if quantity not in QUANTITIES:
        raise _bad("quantity", f"one of {list(QUANTITIES)}")
    if not 1 <= buckets <= MAX_BUCKETS:
        raise _bad("buckets", f"between 1 and {MAX_BUCKETS}")
    sc = sc_svc.get(session, spacecraft_id)
    lo, hi = _range(session, spacecraft_id, from_unix, to_unix)
    plan = corr_svc.plan_correction(session, spacecraft_id, lo, hi)
    tles: list[Any] = []
    oems: list[Any] = []
    mount = np.asarray(sc.config.get("mount", np.eye(3)), dtype=np.float64)
    if quantity == "residual":
        _check_residual(session, plan)
        tles = sc_svc.tles(session, spacecraft_id)
        oems = eph_svc.oems_for(session, spacecraft_id, lo, hi)
    acc = Accumulator.over(lo, hi, buckets)
    level = summaries.level_for((hi - lo) / buckets) if use_summaries else None
    if level is not None and quantity != "residual":
        done = fill(acc, plan, quantity, summaries.load(session, spacecraft_id, level, lo, hi))
        if done:
            plan = replace(plan, passes=[p for p in plan.passes if p[0] not in done])
    session.close()
    for pid, tm in corr_svc.iter_pass_slices(factory, plan):
        t = tm.time_unix
        raw = tm.b_nT + corr_svc.onboard_of(plan, tm)
        v = raw if quantity == "raw" else plan.correct_pass(pid, tm, raw)
        if quantity == "residual":
            try:
                v = v - reference_field_mag_nT(tm, tles, mount, oems)
            except EstimationInputError as exc:
                raise _bad("quantity", str(exc)) from None
        acc.add(t, v)
    return {
        "spacecraft_id": spacecraft_id,
        "quantity": quantity,
        "from": unix_to_iso(lo),
        "to": unix_to_iso(hi),
        "bucket_s": (hi - lo) / buckets,
        "frame": "magnetometer",
        "unit": "nT",
        "estimate_ids": plan.applied_ids if quantity != "raw" else [],
        "applied_terms": plan.applied_terms if quantity != "raw" else [],
        "regressors_missing": plan.regressors_missing if quantity != "raw" else [],
        "buckets": acc.rows(),
    }
