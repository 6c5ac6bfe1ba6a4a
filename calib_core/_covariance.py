"""Covariance of a weighted least-squares fit whose residuals are correlated in time.

The batch-means ("cluster sandwich") estimator over orbit-long batches (Liang & Zeger 1986,
Biometrika 73(1); small-sample practice as in Cameron & Miller 2015, J. Human Resources 50(2)),
scaled by a Student-t factor for the few batches available, and the prior scaling of a refit
against correlated data. The reasoning: docs/methods_derivations.md, "Honest covariance" and
"Prior against correlated data".
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from ._arrays import FloatArray

IntArray = NDArray[np.intp]

#: standard normal CDF at +1 sigma: the quantile of 1-sigma Student-t factors
_ONE_SIGMA_QUANTILE = 0.8413447460685429


@dataclass
class Covariance:
    cov: FloatArray  # (p, p) covariance of the estimate (batch-means sandwich, see below)
    cov_white: FloatArray  # (p, p) Fisher covariance with white residuals (+ prior)
    scale2: float  # residual variance factor: sum w r^2 / (m - p)
    inflation: float  # largest variance ratio, final / white, of the determined parameters
    student: float  # Student-t factor applied to sigma
    clusters: int  # orbit-long batches with data
    measured: bool  # False: too few batches to measure the correlation (see reason)
    reason: str | None


def batch_covariance(
    J: FloatArray,
    r: FloatArray,
    w: FloatArray,
    cluster: IntArray,
    prior_sigma: FloatArray,
    prior_scale: float = 1.0,
) -> Covariance:
    """Covariance of a weighted least-squares fit whose residuals are correlated in time.

    ``J`` (m, p) is the design matrix (Jacobian) at the solution, ``r`` (m,) the residuals,
    ``w`` (m,) relative inverse variances of the rows and ``cluster`` (m,) the orbit-long batch
    of each row; ``prior_sigma`` (p,) the weak prior that bounds undetermined directions.

    The white Fisher covariance is ``C0 = (A + P)^-1`` with ``A = J^T W J / s2``, the variance
    factor ``s2 = sum w r^2 / (m - p)`` from the residuals and ``P`` the prior information. The
    correlated error is measured by batch means: with ``g_c`` the score (``J^T W r / s2``) summed
    over batch c, ``M = t^2 C/(C - p) sum_c g_c g_c^T`` (t the Student-t factor for ``C - p``
    degrees of freedom, ``C/(C - p)`` the small-sample correction) and the covariance of the
    regularised estimate is the sandwich ``C0 (M + P) C0`` (the prior term keeps undetermined
    directions at the prior). Each parameter's variance is then raised, if needed, to at least its
    white value (correlation structure kept). With fewer than ``p + 2`` batches the correlation
    cannot be measured: the errors are then taken as fully correlated (the data carry the
    information of a single row) and ``measured`` is False.

    ``prior_scale`` f > 1 is for an estimate solved with the prior information scaled by f
    against the white data information (see :func:`prior_scale_for`): its sandwich is then
    ``(A + f P)^-1 (M + f^2 P) (A + f P)^-1``, which keeps undetermined directions at the prior.
    """
    m, p = J.shape
    ps = np.asarray(prior_sigma, dtype=np.float64)
    P = np.diag(1.0 / ps**2)
    dof_rows = max(m - p, 1)
    s2 = float(np.sum(w * r * r) / dof_rows) if m else 1.0
    s2 = s2 if s2 > 0 and np.isfinite(s2) else 1.0
    Jw = J * (w / s2)[:, None]
    A = J.T @ Jw
    cov_white = _inv_spd(A + P)
    C, scores = _batch_scores(Jw, r, cluster, p)
    if scores is not None:
        g = scores  # (C, p)
        student = _student(C - p)
        M = (g.T @ g) * (C / (C - p)) * student**2
        f = float(prior_scale)
        C0 = cov_white if f == 1.0 else _inv_spd(A + f * P)
        cov = C0 @ (M + f * f * P) @ C0
        raise_to_white = np.sqrt(np.maximum(1.0, np.diag(cov_white) / np.diag(cov)))
        cov = cov * np.outer(raise_to_white, raise_to_white)
        cov = 0.5 * (cov + cov.T)
        measured, reason = True, None
    else:
        # fully correlated errors: all rows together carry the information of one
        kappa = max(1.0, float(np.sum(w) ** 2 / np.sum(w * w))) if m else 1.0
        cov = _inv_spd(A / kappa + P)
        student = 1.0
        measured = False
        reason = (
            f"only {C} orbit-long block(s) of data; at least {p + 2} are needed to measure the "
            "time-correlated error, so no axis can be given an honest sigma"
        )
    data = np.diag(cov_white) < 0.25 * ps**2  # parameters the data do determine
    ratio = np.diag(cov)[data] / np.diag(cov_white)[data]
    inflation = float(np.max(ratio)) if ratio.size else 1.0
    return Covariance(
        cov=cov,
        cov_white=cov_white,
        scale2=s2,
        inflation=inflation,
        student=student,
        clusters=C,
        measured=measured,
        reason=reason,
    )


#: a refit with the scaled prior is skipped when it would move no parameter by more than this
#: fraction of its sigma (first-order prediction)
_REFIT_SHIFT_SIGMA = 0.01


def prior_scale_for(cv: Covariance, x: FloatArray, prior_sigma: FloatArray) -> float:
    """Factor f for the prior information of a refit, so that the prior weighs against what the
    data really carry rather than their white information; 1.0 when no refit is needed.

    The fit weights rows as if their errors were white; time-correlated errors make the data
    worth ``cv.inflation`` times less (the variance ratio of the determined parameters; ~ the
    number of rows when the correlation cannot be measured). A weak prior (mean 0) then matters
    only in directions the data hardly determine (e.g. the ring-current field against the bias on
    a short Sun-pointing arc), where without this the white-weighted data would pull the estimate
    far beyond what its sigma allows. To first order the refit moves x by
    ``-(f - 1) C_white P x``; if that is below 1 % of every sigma, f = 1 is returned.
    """
    f = max(1.0, float(cv.inflation))
    shift = (f - 1.0) * (cv.cov_white @ (x / np.asarray(prior_sigma) ** 2))
    sigma = np.sqrt(np.clip(np.diag(cv.cov), 1e-30, None))
    return f if float(np.max(np.abs(shift) / sigma)) > _REFIT_SHIFT_SIGMA else 1.0


def _batch_scores(
    Jw: FloatArray, r: FloatArray, cluster: IntArray, p: int
) -> tuple[int, FloatArray | None]:
    """The number of batches C and, when there are at least p + 2, the score of each batch
    (C, p): the rows' ``Jw * r`` summed per batch, in batch order."""
    m = r.size
    ordered = bool(np.all(cluster[1:] >= cluster[:-1]))  # batches of times: in order
    if ordered:
        C = int(np.count_nonzero(cluster[1:] != cluster[:-1])) + 1 if m else 0
    else:
        C = int(np.unique(cluster).size) if m else 0
    if p + 2 > C:
        return C, None
    if ordered:
        Jr, cs = Jw * r[:, None], cluster
    else:
        order = np.argsort(cluster, kind="stable")
        Jr, cs = Jw[order] * r[order][:, None], cluster[order]
    starts = np.flatnonzero(np.r_[True, cs[1:] != cs[:-1]])
    return C, np.asarray(np.add.reduceat(Jr, starts, axis=0), dtype=np.float64)


@functools.lru_cache(maxsize=256)
def _student(dof: int) -> float:
    """The Student-t factor of one sigma for ``dof`` degrees of freedom."""
    return float(stats.t.ppf(_ONE_SIGMA_QUANTILE, dof))


def _inv_spd(a: FloatArray) -> FloatArray:
    out = np.linalg.inv(a)
    return np.asarray(0.5 * (out + out.T), dtype=np.float64)
