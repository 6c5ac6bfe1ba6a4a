"""The result of a companion estimator (``twostep``, ``attitude_ls``) from its :class:`Fit`.

Fills the result fields as ``orbit_geometry`` does (docs/methods.md, "Result fields and
diagnostics"; magnetometer frame, nT): bias and sigma per group, the time-weighted common bias
of per-mode groups, validity per axis, the validity span and the diagnostics. Sigma per axis is
sqrt(statistical^2 + ``model_error_nT``^2); the reason is in docs/methods_derivations.md,
"Model error".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._arrays import BoolArray, FloatArray
from ._blocks import Blocks
from ._companion import Fit, d_matrix, d_sigma_matrix
from ._covariance import Covariance
from ._model_terms import (
    Terms,
    group_polynomial,
    poly_map,
    regressors_report,
    scale_report,
    time_shift_report,
)
from ._ring_current import RING_CURRENT_PRIOR_NT
from .context import Context
from .result import BiasPolynomial, EstimateResult, ModeBias

IntArray = NDArray[np.intp]

_SIGMA_NOTE = (
    "bias sigma = statistical (+) model_error_nT; an unmodelled field constant in the "
    "magnetometer frame over the arc is indistinguishable from the bias (with external_field "
    "'none': the ring current seen from a Sun-pointing attitude, ~25 nT; with 'ring_current' its "
    "uniform part is co-estimated as q); D_sigma is statistical only"
)
#: orbit-long batches a bias group needs before its sigma can be trusted (3 parameters + 2)
MIN_BATCHES_PER_MODE = 5


@dataclass
class _Groups:
    """Per bias group (a mode label, or ``all``): the estimate and what backs it."""

    bias: dict[str, FloatArray] = field(default_factory=dict)
    poly: dict[str, BiasPolynomial] = field(default_factory=dict)
    sigma: dict[str, FloatArray] = field(default_factory=dict)  # statistical (+) model error
    valid: dict[str, BoolArray] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)  # data time of the used blocks
    batches: dict[str, int] = field(default_factory=dict)  # orbit-long batches with used blocks
    why: dict[str, str] = field(default_factory=dict)  # why some axes are not valid


def _group_estimates(ctx: Context, fit: Fit, terms: Terms, epoch_unix: float) -> _Groups:
    """Bias Delta(epoch), its polynomial, sigma and validity of every group of the fit's layout
    (sigma of Delta(epoch) from the coefficients' covariance)."""
    cfg = ctx.config
    blocks, layout, cv = fit.blocks, fit.layout, fit.covariance
    group = layout.group_of(blocks.mode)
    cluster = ctx.batch_ids(blocks, fit.period_s)
    step = blocks.sample_step_s if blocks.sample_step_s > 0 else 1.0
    model2 = float(cfg.model_error_nT) ** 2  # reference-field error: does not average down
    out = _Groups()
    for g, label in enumerate(layout.groups):
        sel = fit.used & (group == g)
        out.poly[label], cov_epoch = group_polynomial(fit, g, terms, epoch_unix)
        out.bias[label] = out.poly[label].coefficients_nT[:, 0].copy()
        out.sigma[label] = np.sqrt(np.clip(np.diag(cov_epoch), 0.0, None) + model2)
        out.batches[label] = int(np.unique(cluster[sel]).size)
        out.seconds[label] = float(np.sum(blocks.count[sel])) * step
        out.valid[label] = (
            (out.sigma[label] <= cfg.max_sigma_nT)
            & np.full(3, cv.measured and out.batches[label] >= MIN_BATCHES_PER_MODE)
            & np.isfinite(out.bias[label])
        )
        if not out.valid[label].all():
            out.why[label] = _group_reason(
                out.valid[label], out.sigma[label], out.batches[label], cfg.max_sigma_nT, cv
            )
    if fit.failure is not None:
        out.valid = {label: np.zeros(3, dtype=bool) for label in out.valid}
    return out


def _common_bias(
    ctx: Context, fit: Fit, groups: _Groups, terms: Terms, epoch_unix: float
) -> tuple[BiasPolynomial, FloatArray, BoolArray]:
    """The common Delta(t), sigma of Delta(epoch) and validity: the single group's, or the
    time-weighted mean of the modes' polynomials (covariance from the joint one), valid only
    where every mode is."""
    cfg, layout = ctx.config, fit.layout
    if layout.groups == ("all",):
        return groups.poly["all"], groups.sigma["all"], groups.valid["all"]
    order = [g for g in layout.groups if groups.seconds[g] > 0]
    if not order:
        zero = BiasPolynomial.constant(np.zeros(3), epoch_unix)
        return zero, np.full(3, float(cfg.bias_prior_nT)), np.zeros(3, dtype=bool)
    total = sum(groups.seconds[g] for g in order)
    L = np.zeros((3 * (terms.degree + 1), layout.p))
    for g in order:
        L += groups.seconds[g] / total * poly_map(layout, layout.groups.index(g), terms, epoch_unix)
    d = terms.degree
    cov = L @ fit.covariance.cov @ L.T
    n = d + 1
    per_axis = np.stack([cov[i * n : (i + 1) * n, i * n : (i + 1) * n] for i in range(3)])
    poly = BiasPolynomial(d, (L @ fit.x).reshape(3, n), epoch_unix, covariance_nT2=per_axis)
    model2 = float(cfg.model_error_nT) ** 2
    sigma = np.sqrt(np.clip(per_axis[:, 0, 0], 0.0, None) + model2)
    valid = np.logical_and.reduce([groups.valid[g] for g in order])
    return poly, sigma, valid


def _diagnostics(ctx: Context, fit: Fit, groups: _Groups) -> dict[str, Any]:
    """Decimation, covariance, D and ring-current diagnostics, then the estimator's own."""
    cfg = ctx.config
    blocks, layout, cv = fit.blocks, fit.layout, fit.covariance
    diag: dict[str, Any] = {
        "frame": "magnetometer",
        "attitude": "quaternions" if ctx.tm.has_quaternions else "nominal",
        "ephemeris": ctx.ephemeris_kinds,
        "decimation": {
            "max_rate_Hz": 1.0 / blocks.block_s,
            "block_s": blocks.block_s,
            "blocks": len(blocks),
            "median_samples_per_block": float(np.median(blocks.count)) if len(blocks) else 0.0,
            "note": "block means inside single-mode gap-free stretches",
        },
        "windows": "orbit-long batches of the batch-means covariance (not averaging windows)",
        "orbit_period_s": fit.period_s,
        "covariance": {
            "residual_variance_factor": cv.scale2,
            "correlation_inflation": cv.inflation,
            "student_factor": cv.student,
            "batches": cv.clusters,
            "batches_by_mode": groups.batches if cfg.per_mode else None,
            "correlation_measured": cv.measured,
        },
        "samples_excluded": int(ctx.n - int(np.sum(blocks.count))),
        "samples_clipped": int(np.sum(blocks.count[~fit.used])),
        "sigma_excludes": _SIGMA_NOTE,
    }
    if layout.full:
        diag["D"] = d_matrix(fit.x[layout.d]).tolist()
        diag["D_sigma"] = d_sigma_matrix(cv.cov[layout.d, layout.d]).tolist()
        diag["D_convention"] = "B_mag = (I + D) B_true,mag + b (symmetric D, magnetometer frame)"
    if layout.external:
        q_sigma = float(np.sqrt(max(float(cv.cov[layout.q, layout.q]), 0.0)))
        diag["external_field_nT"] = {
            "q": float(fit.x[layout.q]),
            "sigma": q_sigma,
            "prior_sigma": RING_CURRENT_PRIOR_NT,
            "determined": bool(q_sigma < 0.5 * RING_CURRENT_PRIOR_NT),
            "model": "ring_current: uniform field q * d, d the IGRF-14 dipole axis (to the north "
            "geomagnetic pole) in ECI; q < 0 for a ring current (sign of Dst); sigma statistical",
        }
    diag.update(fit.diagnostics)
    if cfg.per_mode and groups.why:
        diag["per_mode_reasons"] = groups.why
    return diag


def _add_reason(diag: dict[str, Any], fit: Fit, why: dict[str, str], valid: BoolArray) -> None:
    """Why the estimate (``reason``) or some of its axes (``invalid_axes_reason``) is not valid."""
    cv = fit.covariance
    reason = cv.reason if fit.failure is None else fit.failure
    if reason is None and not bool(np.all(valid)):
        if fit.layout.groups == ("all",):
            reason = why.get("all")
        else:
            reason = "the common bias is valid only where every mode is; " + "; ".join(
                f"{m}: {r}" for m, r in why.items()
            )
    if reason is not None and not (bool(np.any(valid)) and fit.failure is None):
        diag["reason"] = reason
    elif reason is not None:
        diag["invalid_axes_reason"] = reason


def assemble_result(
    ctx: Context, fit: Fit, terms: Terms, rate_max_nT_s: float = 0.0
) -> EstimateResult:
    """The result fields as ``orbit_geometry`` fills them (docs/methods.md, "Result fields").

    Sigma per axis is sqrt(statistical^2 + ``model_error_nT``^2). An axis of a group is valid when
    its sigma is at most ``max_sigma_nT``, the time-correlated
    error could be measured and the group has at least ``MIN_BATCHES_PER_MODE`` orbit-long
    batches. With groups per mode, the common bias is the time-weighted mean of the modes (its
    covariance from the joint one) and is valid only where every mode is valid.
    """
    cfg = ctx.config
    idx_used = _used_samples(fit.blocks, fit.used)
    if idx_used.size:
        valid_from, valid_to = float(ctx.t[idx_used[0]]), float(ctx.t[idx_used[-1]])
    else:
        valid_from, valid_to = float(ctx.t[0]), float(ctx.t[-1])
    groups = _group_estimates(ctx, fit, terms, valid_to)
    poly, sigma, valid = _common_bias(ctx, fit, groups, terms, valid_to)
    bias = poly.coefficients_nT[:, 0].copy()
    valid = valid & span_sigma_ok(poly, valid_from, cfg.max_sigma_nT, cfg.model_error_nT)
    if not idx_used.size:
        valid = np.zeros(3, dtype=bool)
    per_mode: dict[str, ModeBias] | None = None
    if cfg.per_mode:
        per_mode = {
            g: ModeBias(
                bias_nT=groups.bias[g],
                sigma_nT=groups.sigma[g],
                valid_axes=groups.valid[g],
                poly=groups.poly[g],
            )
            for g in fit.layout.groups
        }
    diag = _diagnostics(ctx, fit, groups)
    _add_reason(diag, fit, groups.why, valid)
    samples_used = int(idx_used.size)
    usable = bool(fit.failure is None and fit.covariance.measured and idx_used.size)
    return EstimateResult(
        method=fit.method,
        bias_nT=np.asarray(bias, dtype=np.float64),
        sigma_nT=np.asarray(sigma, dtype=np.float64),
        valid_axes=np.asarray(valid, dtype=bool),
        valid_from_unix=valid_from,
        valid_to_unix=valid_to,
        samples_used=samples_used,
        samples_rejected=int(ctx.n - samples_used),
        samples_total=ctx.n,
        windows=fit.covariance.clusters,
        config=cfg.to_dict(),
        geometric_residual_nT=None,
        per_mode=per_mode,
        poly=poly,
        residual_rms_nT=fit.residual_rms_nT,
        diagnostics=diag,
        regressors=regressors_report(ctx, fit, terms, usable),
        scale=scale_report(ctx, fit, usable),
        time_shift_s=time_shift_report(ctx, fit, rate_max_nT_s, usable),
    )


def _group_reason(
    valid: BoolArray, sigma: FloatArray, n_batches: int, max_sigma: float, cv: Covariance
) -> str:
    """Why some axes of one bias group are not valid (for the diagnostics)."""
    if not cv.measured and cv.reason is not None:
        return cv.reason
    if n_batches < MIN_BATCHES_PER_MODE:
        return (
            f"only {n_batches} orbit-long batch(es) of data; at least {MIN_BATCHES_PER_MODE} "
            "are needed to measure the time-correlated error"
        )
    axes = ", ".join(ax for ax, v in zip("xyz", valid, strict=True) if not v)
    top = float(np.max(sigma[~valid])) if np.any(~valid) else 0.0
    return f"sigma of axis {axes} above max_sigma_nT = {max_sigma:g} nT (up to {top:.0f} nT)"


def _used_samples(blocks: Blocks, used: BoolArray) -> IntArray:
    if len(blocks) == 0 or not np.any(used):
        return np.zeros(0, dtype=np.intp)
    per_sample = np.repeat(used, blocks.count)
    return np.asarray(blocks.index[per_sample], dtype=np.intp)


def span_sigma_ok(
    poly: BiasPolynomial, valid_from: float, max_sigma_nT: float, model_error_nT: float
) -> BoolArray:
    """Axes whose Delta(t) is known to ``max_sigma_nT`` over the whole span (a polynomial of
    degree >= 1 is least certain at the span's ends); a constant passes trivially."""
    if poly.degree == 0 or poly.covariance_nT2 is None:
        return np.ones(3, dtype=bool)
    t = np.linspace(valid_from, poly.t0_unix, 9)
    sig = np.sqrt(poly.sigma_at(t) ** 2 + model_error_nT**2)
    return np.asarray(np.all(sig <= max_sigma_nT, axis=0), dtype=bool)
