"""Synthetic estimates with known fields, stored as a finished job would store them (helpers
shared by the bias tests; no tests here)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from app.db.jobs_models import Estimate
from app.services.estimates import store_estimates
from calib_core import BiasPolynomial, EstimateResult, ModeBias
from tests.helpers.factories import T0_UNIX

HOUR_S = 3600.0


def make_result(
    *,
    method: str = "orbit_geometry",
    bias: Sequence[float] = (1000.0, -800.0, 600.0),
    sigma: Sequence[float] = (2.0, 2.0, 2.0),
    valid: Sequence[bool] = (True, True, True),
    valid_from: float = T0_UNIX,
    valid_to: float = T0_UNIX + 24 * HOUR_S,
    drift_nT_per_h: Sequence[float] | None = None,
    per_mode: dict[str, dict[str, Any]] | None = None,
) -> EstimateResult:
    """``bias`` is Delta(valid_to); with ``drift_nT_per_h`` Delta(t) is linear, t0 = valid_to.
    ``per_mode``: {mode: {"bias", "sigma", "valid"}} (constant per-mode biases)."""
    b = np.asarray(bias, dtype=np.float64)
    poly = None
    if drift_nT_per_h is not None:
        slope = np.asarray(drift_nT_per_h, dtype=np.float64) / HOUR_S
        poly = BiasPolynomial(
            degree=1, coefficients_nT=np.stack([b, slope], axis=1), t0_unix=valid_to
        )
    pm = None
    if per_mode is not None:
        pm = {
            k: ModeBias(
                bias_nT=np.asarray(v["bias"], dtype=np.float64),
                sigma_nT=np.asarray(v.get("sigma", (2.0, 2.0, 2.0)), dtype=np.float64),
                valid_axes=np.asarray(v["valid"], dtype=bool),
            )
            for k, v in per_mode.items()
        }
    return EstimateResult(
        method=method,
        bias_nT=b,
        sigma_nT=np.asarray(sigma, dtype=np.float64),
        valid_axes=np.asarray(valid, dtype=bool),
        valid_from_unix=float(valid_from),
        valid_to_unix=float(valid_to),
        samples_used=1000,
        samples_rejected=3,
        windows=10,
        config={"method": method},
        poly=poly,
        per_mode=pm,
    )


def store(
    session: Session,
    spacecraft_id: int,
    *results: EstimateResult,
    job_id: int | None = None,
    alert_sigma: float = 5.0,
) -> list[Estimate]:
    rows = store_estimates(session, spacecraft_id, job_id, list(results), alert_sigma=alert_sigma)
    session.commit()
    return rows
