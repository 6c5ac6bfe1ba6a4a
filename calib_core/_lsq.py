"""Weighted least squares with a weak Gaussian prior, shared by the estimators.

Directions the data do not determine are regularised by the prior (1-sigma ``prior_sigma``,
a physical bound on the bias magnitude); they come out with a posterior sigma near the prior and
are therefore reported invalid by the sigma threshold. This is the observability test of the
method (docs/methods.md): a threshold with a physical meaning (the sigma it implies) instead of
a machine-epsilon rank test, which attitude jitter would always pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ._arrays import FloatArray


@dataclass
class LsqSolution:
    x: FloatArray  # (p,)
    cov: FloatArray  # (p, p) posterior covariance
    gain: FloatArray  # (p, m): x = gain @ y (linear in the data)

    def sigma(self) -> FloatArray:
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))


def solve_with_prior(
    G: FloatArray,
    y: FloatArray,
    weights: FloatArray,
    prior_sigma: float | FloatArray,
    prior_mean: FloatArray | None = None,
) -> LsqSolution:
    """Minimise sum w (G x - y)^2 + |(x - x0) / prior_sigma|^2.

    ``weights`` are inverse variances of the rows. Returns the solution, its covariance
    (inverse of the information matrix including the prior) and the linear gain matrix.
    """
    G = np.asarray(G, dtype=np.float64)
    p = G.shape[1]
    y = np.asarray(y, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    ps = np.broadcast_to(np.asarray(prior_sigma, dtype=np.float64), (p,))
    x0 = np.zeros(p) if prior_mean is None else np.asarray(prior_mean, dtype=np.float64)
    Gw = G * w[:, None]
    info = G.T @ Gw + np.diag(1.0 / ps**2)
    # symmetric positive definite by construction (prior term); Cholesky-based inverse
    cov = np.linalg.inv(info)
    cov = 0.5 * (cov + cov.T)
    gain = cov @ Gw.T
    x = gain @ y + cov @ (x0 / ps**2)
    return LsqSolution(x=x, cov=cov, gain=gain)


def solve_x(
    G: FloatArray,
    y: FloatArray,
    weights: FloatArray,
    prior_sigma: float | FloatArray,
    prior_mean: FloatArray | None = None,
) -> FloatArray:
    """The solution of :func:`solve_with_prior` alone (no covariance, no gain matrix): the
    normal equations with the prior, solved by Cholesky factorisation."""
    G = np.asarray(G, dtype=np.float64)
    p = G.shape[1]
    w = np.asarray(weights, dtype=np.float64)
    ps2 = np.broadcast_to(np.asarray(prior_sigma, dtype=np.float64), (p,)) ** 2
    Gw = G * w[:, None]
    info = G.T @ Gw
    info[np.diag_indices(p)] += 1.0 / ps2
    rhs = Gw.T @ np.asarray(y, dtype=np.float64)
    if prior_mean is not None:
        rhs += np.asarray(prior_mean, dtype=np.float64) / ps2
    try:
        c = scipy.linalg.cho_factor(info, check_finite=False)
        x = scipy.linalg.cho_solve(c, rhs, check_finite=False)
    except np.linalg.LinAlgError:
        x = np.linalg.solve(info, rhs)
    return np.asarray(x, dtype=np.float64)


def rotate_covariance(cov: FloatArray, R: FloatArray) -> FloatArray:
    """Covariance of R @ x given the covariance of x."""
    out = R @ cov @ R.T
    return np.asarray(0.5 * (out + out.T), dtype=np.float64)
