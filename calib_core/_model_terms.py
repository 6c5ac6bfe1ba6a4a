"""The time-varying bias b(t) = Delta(t) + K (h(t) - h_ref) of the companion estimators.

Per block k (block means, :mod:`calib_core._blocks`) the bias of group g is
``offset_g + sum_c basis[k, c] * coef_c`` with the basis columns tau^1 .. tau^d
(tau = (t - t0) / span, t0 the last candidate sample, span the data span, so |tau| <= 1) and the
normalised regressors u_m = (h_m - h_ref,m) / s_m (h_ref the mean, s the standard deviation of
the block means; a regressor whose s is below its ``regressor_min_std`` gets a zero column and is
reported invalid). The coefficients are in nT; :func:`bias_terms_report` converts them to the
polynomial in seconds about the epoch and to K in nT per unit, with sigma from the fit's
covariance (docs/methods.md, "The full sensor model").
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from math import comb
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from ._arrays import BoolArray, FloatArray
from ._blocks import Blocks, orbit_period_s
from ._companion import Fit, Layout, d_matrix, d_sigma_matrix
from .config import EstimationConfig
from .context import Context
from .result import BiasPolynomial

#: a parameter is determined by the data only if its sigma is below this fraction of its prior
_DETERMINED_PRIOR_FRACTION = 0.5
#: an unmodelled field (reference-field error, ``model_error_nT``) correlated with a regressor or
#: with dB/dt aliases into its coefficient; the coefficient's sigma includes this fraction of
#: ``model_error_nT`` per regressor standard deviation (or per rms dB/dt) as a floor
MODEL_ERROR_FRACTION = 0.5
#: the same for ``twostep`` fitting D: seeing only |B|, it confounds the terms of D with a
#: regressor locked to the orbital phase, and the aliasing is larger; bench/model_sweep.py
#: (100 runs) needed 0.71 for every K within 3 sigma (twostep, 3-day EP, battery current)
TWOSTEP_FULL_MODEL_ERROR_FRACTION = 0.75
#: the same for the time shift (the reference-field error is nearly uncorrelated with dB/dt,
#: which is dominated by the orbital rotation of the main field in the body frame)
TIME_SHIFT_MODEL_ERROR_FRACTION = 0.1
#: significance level of the degree test of ``poly_degree: "auto"``
AUTO_ALPHA = 0.01


@dataclass(frozen=True)
class Terms:
    """Basis of the drift and regressor terms at the blocks (see the module docstring)."""

    t0_unix: float
    span_s: float
    degree: int
    tau: FloatArray  # (K,)
    names: tuple[str, ...]
    h_ref: FloatArray  # (m,) mean of each regressor, its unit
    h_std: FloatArray  # (m,) standard deviation of the block means, its unit
    h_dev_max: FloatArray  # (m,) largest |h - h_ref| of the block means
    fitted: BoolArray  # (m,) enough variation to be fitted
    u: FloatArray  # (K, m) normalised regressors (0 where not fitted)

    def at_degree(self, degree: int) -> Terms:
        """The same basis with drift terms up to ``degree``."""
        return dataclasses.replace(self, degree=int(degree))

    @property
    def basis(self) -> FloatArray:
        """(K, degree + m): tau^1 .. tau^d, then u."""
        powers = self.tau[:, None] ** np.arange(1, self.degree + 1)[None, :]
        return np.asarray(np.hstack([powers, self.u]), dtype=np.float64)


def make_terms(ctx: Context, blocks: Blocks, degree: int) -> Terms:
    """The drift and regressor basis of ``blocks`` (the configured regressors)."""
    names = tuple(ctx.config.regressors)
    t0 = float(blocks.last_unix) if len(blocks) else float(ctx.t[-1])
    span = max(float(blocks.last_unix - blocks.first_unix) if len(blocks) else 0.0, 1.0)
    tau = (blocks.t_unix - t0) / span
    m = len(names)
    if m and len(blocks):
        h = blocks.mean(ctx.regressor_values)  # (K, m)
        w = blocks.count.astype(np.float64)
        h_ref = np.sum(w[:, None] * h, axis=0) / np.sum(w)
        dev = h - h_ref
        h_std = np.sqrt(np.sum(w[:, None] * dev**2, axis=0) / np.sum(w))
        min_std = np.array([ctx.config.min_std_for(n) for n in names])
        fitted = h_std >= np.maximum(min_std, 1e-12)
        u = np.where(fitted, dev / np.where(fitted, h_std, 1.0), 0.0)
        dev_max = np.max(np.abs(dev), axis=0)
    else:
        h_ref = h_std = dev_max = np.zeros(m)
        fitted = np.zeros(m, dtype=bool)
        u = np.zeros((len(blocks), m))
    return Terms(t0, span, degree, tau, names, h_ref, h_std, dev_max, fitted, u)


def block_basics(ctx: Context, blocks: Blocks) -> tuple[Terms, float, FloatArray]:
    """What ``twostep`` and ``attitude_ls`` both need of a block plan, made once per plan
    (:meth:`Context.for_blocks`): the drift and regressor basis at degree 0, the orbit
    period (s) and the block means of the measured field ((K, 3), magnetometer frame, nT)."""
    terms = ctx.for_blocks(blocks, "terms", lambda: make_terms(ctx, blocks, 0))
    period_s = ctx.for_blocks(
        blocks, "period", lambda: orbit_period_s(ctx.r_km, ctx.v_km_s, blocks.index)
    )
    b_mean = ctx.for_blocks(blocks, "b_mean", lambda: blocks.mean(ctx.tm.b_nT))
    return terms, period_s, b_mean


def bias_design(layout: Layout, group: NDArray[np.intp], basis: FloatArray) -> FloatArray:
    """(K, 3, n_bias_terms): d b_k / d x for the offsets, drift and regressor terms."""
    K = group.size
    G = np.zeros((K, 3, layout.n_bias_terms))
    rows = np.arange(K)
    for i in range(3):
        G[rows, i, 3 * group + i] = 1.0
        G[:, i, layout.n_offsets + i :: 3] = basis
    return G


def bias_at_blocks(
    x: FloatArray, layout: Layout, group: NDArray[np.intp], basis: FloatArray
) -> FloatArray:
    """(K, 3) bias of each block from the solution ``x``."""
    offsets = x[: layout.n_offsets].reshape(-1, 3)
    if offsets.shape[0] > 1:  # one group: broadcast instead of gathered
        offsets = offsets[group]
    coef = x[layout.n_offsets : layout.n_bias_terms].reshape(-1, 3)
    return np.asarray(offsets + basis @ coef, dtype=np.float64)


def poly_map(layout: Layout, g: int, terms: Terms, epoch_unix: float) -> FloatArray:
    """(3 (d + 1), p) linear map from the solution to group g's polynomial coefficients about
    the epoch, axis-major (x: c0 .. cd, y: ..), in nT / s**j."""
    d = terms.degree
    delta = epoch_unix - terms.t0_unix
    L = np.zeros((3, d + 1, layout.p))
    for i in range(3):
        L[i, 0, 3 * g + i] = 1.0
        for j in range(1, d + 1):
            col = layout.n_offsets + 3 * (j - 1) + i
            scale = terms.span_s ** (-j)
            for k in range(j + 1):
                L[i, k, col] += scale * comb(j, k) * delta ** (j - k)
    return L.reshape(3 * (d + 1), layout.p)


def group_polynomial(
    fit: Fit, g: int, terms: Terms, epoch_unix: float
) -> tuple[BiasPolynomial, FloatArray]:
    """Group g's Delta(t) about the epoch, and the (3, 3) covariance of Delta(epoch)."""
    d = terms.degree
    L = poly_map(fit.layout, g, terms, epoch_unix)
    coeffs = (L @ fit.x).reshape(3, d + 1)
    cov = L @ fit.covariance.cov @ L.T
    n = d + 1
    per_axis = np.stack([cov[i * n : (i + 1) * n, i * n : (i + 1) * n] for i in range(3)])
    pick = np.arange(3) * (d + 1)
    poly = BiasPolynomial(d, coeffs, epoch_unix, covariance_nT2=per_axis)
    return poly, np.asarray(cov[np.ix_(pick, pick)], dtype=np.float64)


def _determined(sigma: FloatArray, prior: FloatArray) -> BoolArray:
    return np.asarray(sigma < _DETERMINED_PRIOR_FRACTION * prior, dtype=bool)


def regressors_report(ctx: Context, fit: Fit, terms: Terms, usable: bool) -> dict[str, Any] | None:
    """``regressors`` result field: K (nT per unit) with sigma and validity per coefficient.

    A coefficient is valid when the regressor varied enough to be fitted, the data determine it
    (sigma below half the prior) and its term is known to ``max_sigma_nT`` over the data:
    sigma_K * max |h - h_ref| <= max_sigma_nT. Sigma_K includes the model-error floor
    ``MODEL_ERROR_FRACTION * model_error_nT / std(h)`` (``TWOSTEP_FULL_MODEL_ERROR_FRACTION`` for
    ``twostep`` with D).
    """
    if not terms.names:
        return None
    lay, cv = fit.layout, fit.covariance
    prior = lay.prior_sigma(ctx.config.bias_prior_nT)
    twostep_d = fit.method == "twostep" and lay.full
    fraction = TWOSTEP_FULL_MODEL_ERROR_FRACTION if twostep_d else MODEL_ERROR_FRACTION
    out: dict[str, Any] = {}
    for m, name in enumerate(terms.names):
        sl = slice(lay.reg.start + 3 * m, lay.reg.start + 3 * m + 3)
        s = terms.h_std[m] if terms.fitted[m] else 1.0
        k = fit.x[sl] / s
        # statistical (+) the model-error floor: an unmodelled field correlated with h
        floor2 = (fraction * ctx.config.model_error_nT) ** 2
        sig = np.sqrt(np.clip(np.diag(cv.cov[sl, sl]), 0.0, None) + floor2) / s
        valid = (
            np.full(3, bool(terms.fitted[m]) and usable)
            & _determined(sig * s, prior[sl])
            & (sig * terms.h_dev_max[m] <= ctx.config.max_sigma_nT)
        )
        entry: dict[str, Any] = {
            "coefficients": [float(v) for v in k],
            "sigma": [float(v) for v in sig],
            "valid": [bool(v) for v in valid],
            "reference": float(terms.h_ref[m]),
            "std": float(terms.h_std[m]),
            "unit": "nT per unit of the column (temperature: degC)",
        }
        if not terms.fitted[m]:
            entry["coefficients"] = [0.0, 0.0, 0.0]
            entry["reason"] = (
                f"too little variation: std {terms.h_std[m]:.3g} below regressor_min_std "
                f"{ctx.config.min_std_for(name):.3g}; not fitted"
            )
        elif not bool(valid.all()):
            entry["reason"] = "not determined to max_sigma_nT over the data range"
        out[name] = entry
    return out


def scale_report(ctx: Context, fit: Fit, usable: bool) -> dict[str, Any] | None:
    """``scale`` result field: D with sigma; a term is valid when sigma_D * max|B_ref| is at
    most ``max_sigma_nT`` (its effect on the corrected field is then known to that); max|B_ref|
    over the fit's block means (``fit.reference_max_nT``), else over the samples."""
    lay, cv = fit.layout, fit.covariance
    if not lay.full:
        return None
    sig = d_sigma_matrix(cv.cov[lay.d, lay.d])
    if fit.reference_max_nT is not None:
        b_max = fit.reference_max_nT
    else:
        b_max = float(np.nanmax(ctx.b_ref_norm_nT)) if ctx.n else 0.0
    valid = (sig * b_max <= ctx.config.max_sigma_nT) & usable
    return {
        "matrix": d_matrix(fit.x[lay.d]).tolist(),
        "sigma": sig.tolist(),
        "valid": valid.tolist(),
        "convention": "B_mag = (I + D) B_true,mag + b(t); symmetric D, magnetometer frame",
    }


def time_shift_report(
    ctx: Context, fit: Fit, rate_max_nT_s: float, usable: bool
) -> dict[str, Any] | None:
    """``time_shift_s`` result field; valid when determined (sigma below half the prior) and
    sigma * max|dB/dt| is at most ``max_sigma_nT``. Sigma includes the model-error floor
    ``TIME_SHIFT_MODEL_ERROR_FRACTION * model_error_nT / rms|dB/dt|``."""
    rate_rms_nT_s = float(fit.diagnostics.get("field_rate_rms_nT_s", rate_max_nT_s))
    lay, cv = fit.layout, fit.covariance
    if not lay.time_shift:
        return None
    prior = lay.prior_sigma(ctx.config.bias_prior_nT)[lay.dt]
    floor = TIME_SHIFT_MODEL_ERROR_FRACTION * ctx.config.model_error_nT / max(rate_rms_nT_s, 1e-9)
    sig = float(np.sqrt(max(float(cv.cov[lay.dt, lay.dt]), 0.0) + floor**2))
    valid = usable and sig < _DETERMINED_PRIOR_FRACTION * prior
    valid = valid and sig * rate_max_nT_s <= ctx.config.max_sigma_nT
    return {
        "value": float(fit.x[lay.dt]),
        "sigma": sig,
        "valid": bool(valid),
        "convention": "the sample tagged t was measured at t + value (s)",
    }


def degree_test(fit: Fit, terms: Terms) -> dict[str, Any]:
    """Wald F-test that the highest-degree drift terms (3 axes) are zero, with the fit's
    (batch-means) covariance: F = c^T C^-1 c / 3 against F(3, batches - p)."""
    if terms.degree < 1:
        return wald_f_test(fit.x, fit.covariance.cov, np.zeros(0, dtype=np.intp), 1)
    drift = fit.layout.drift
    idx = np.arange(drift.stop - 3, drift.stop)
    dof = max(fit.covariance.clusters - fit.layout.p, 1)
    return wald_f_test(fit.x, fit.covariance.cov, idx, dof)


def wald_f_test(x: FloatArray, cov: FloatArray, idx: NDArray[np.intp], dof: int) -> dict[str, Any]:
    """Wald F-test that ``x[idx]`` is zero: F = x^T C^-1 x / q against F(q, dof)."""
    q = int(idx.size)
    if q == 0:
        return {"F": None, "p_value": None, "dof": None}
    c = x[idx]
    w = float(c @ np.linalg.solve(cov[np.ix_(idx, idx)], c))
    f = w / q
    return {"F": f, "p_value": float(stats.f.sf(f, q, dof)), "dof": [q, int(dof)]}


def resolved_degree(config: EstimationConfig, method: str) -> int:
    """The integer ``poly_degree`` of a method (``"auto"`` is resolved by
    :func:`calib_core.estimate.estimate`, which runs the method at each candidate degree)."""
    d = config.degree_for(method)
    if d == "auto":
        raise ValueError("poly_degree 'auto' is resolved by calib_core.estimate(), not here")
    return int(d)
