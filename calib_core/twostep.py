"""The ``twostep`` estimator: attitude-independent bias (and scale) from field magnitudes.

Alonso & Shuster (2002), "TWOSTEP: A fast robust algorithm for attitude-independent
magnetometer-bias determination", J. Astronaut. Sci. 50(4), 433-451; and "Complete linear
attitude-independent magnetometer calibration", ibid., 477-490 (for D).

Model, magnetometer frame, nT: ``|(I + D)^-1 (B_k - b)|^2 = |H_k + q d_k|^2`` with H_k the
IGRF-14 field at the ephemeris (ECI), b the bias, D the symmetric scale/non-orthogonality
matrix (``full: true``) and q the ring-current field along the dipole axis d_k
(``external_field``). A centred linear step starts a Gauss-Newton fit with a weak prior, on
block means (:mod:`calib_core._blocks`), with the batch-means covariance
(:mod:`calib_core._covariance`). Derivation, weights and validity: docs/methods_derivations.md,
"twostep".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._arrays import BoolArray, FloatArray
from ._assemble import assemble_result
from ._blocks import Blocks
from ._companion import Fit, Layout, d_matrix, empty_fit, robust_keep, with_model_check
from ._covariance import batch_covariance, prior_scale_for
from ._lsq import solve_x
from ._model_terms import (
    Terms,
    bias_at_blocks,
    bias_design,
    block_basics,
    degree_test,
    resolved_degree,
)
from ._ring_current import RING_CURRENT_PRIOR_NT, ring_current_axis_by_block
from .context import Context
from .result import EstimateResult

IntArray = NDArray[np.intp]

#: Gauss-Newton stops when the bias step is below this (nT) and D's below 1e-9
_GN_TOL_NT = 1e-4
_GN_MAX_ITER = 30


def _quadratic_features(B: FloatArray) -> FloatArray:
    """(K, 6): B^T E B = sum_k q_k e_k for the terms (xx, yy, zz, xy, xz, yz) of E."""
    x, y, z = B[:, 0], B[:, 1], B[:, 2]
    return np.stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z], axis=1)


def _group_design(B: FloatArray, group: IntArray, layout: Layout, scale: FloatArray) -> FloatArray:
    """(K, 3 groups) block of a design matrix: ``scale * B`` in the columns of each row's group."""
    G = np.zeros((B.shape[0], 3 * len(layout.groups)))
    cols = 3 * group[:, None] + np.arange(3)[None, :]
    np.put_along_axis(G, cols, scale[:, None] * B, axis=1)
    return G


def _centre(a: FloatArray, group: IntArray, w: FloatArray, n_groups: int) -> FloatArray:
    """Subtract each group's weighted mean (rows of ``a``)."""
    flat = a.reshape(a.shape[0], -1)
    vals = w[:, None] * flat
    # per column, the rows summed in order (as np.add.at, which is slower)
    sums = np.zeros((n_groups, flat.shape[1]))
    for c in range(flat.shape[1]):
        sums[:, c] = np.bincount(group, weights=vals[:, c], minlength=n_groups)
    sw = np.bincount(group, weights=w, minlength=n_groups)
    means = sums / np.where(sw > 0, sw, 1.0)[:, None]
    return np.asarray((flat - means[group]).reshape(a.shape), dtype=np.float64)


def _linear_step(
    data: _Data,
    w: FloatArray,
    group: IntArray,
    layout: Layout,
    bias_prior_nT: float,
) -> FloatArray:
    """Centred linear estimate -> initial (b per group, drift and regressor terms, D terms, q).

    The drift and regressor terms enter as 2 B . c u (the square of the varying bias, small
    against |B|^2, is left to the Gauss-Newton steps)."""
    B, target, Hd = data.B, data.target, data.Hd
    k = len(layout.groups)
    nb = layout.n_bias_terms
    z = np.einsum("ki,ki->k", B, B) - target
    varying = (2.0 * B[:, None, :] * data.basis[:, :, None]).reshape(B.shape[0], -1)
    cols = [_group_design(B, group, layout, np.full(B.shape[0], 2.0)), varying]
    prior = [np.full(nb, bias_prior_nT)]
    if layout.full:
        cols.append(-_quadratic_features(B))
        prior.append(np.full(6, 0.2))  # E = 2 D + D^2
    if layout.external:
        assert Hd is not None
        # |H + q d|^2 = |H|^2 + 2 q H.d + q^2: linear in q up to a constant, removed by centring
        cols.append(2.0 * Hd[:, None])
        prior.append(np.full(1, RING_CURRENT_PRIOR_NT))
    G = np.concatenate(cols, axis=1)
    Gc = _centre(G, group, w, k)
    zc = _centre(z, group, w, k)
    sol_x = solve_x(Gc, zc, w, np.concatenate(prior))
    x = np.zeros(layout.p)
    c = sol_x[:nb].reshape(-1, 3)
    if layout.full:
        E = d_matrix(sol_x[nb : nb + 6])
        evals, evecs = np.linalg.eigh(np.eye(3) + E)
        if np.all(evals > 0.25):
            inv_sqrt = (evecs / np.sqrt(evals)) @ evecs.T  # (I + E)^-1/2 = I + D
            D = inv_sqrt - np.eye(3)
            x[layout.d] = [D[0, 0], D[1, 1], D[2, 2], D[0, 1], D[0, 2], D[1, 2]]
            c = c @ (inv_sqrt @ inv_sqrt).T  # b = (I + E)^-1 c
    x[:nb] = c.reshape(-1)
    if layout.external:
        x[layout.q] = sol_x[-1]
    return x


def _bias_columns(layout: Layout, group: IntArray, basis: FloatArray) -> FloatArray:
    """(K, n_bias_terms): d b_k / d x of each bias term on the one axis it moves, term j axis
    j % 3 (:func:`calib_core._model_terms.bias_design`, whose other axes are zeros)."""
    cols = np.arange(layout.n_bias_terms)
    return np.ascontiguousarray(bias_design(layout, group, basis)[:, cols % 3, cols])


#: the pairs of axes of D's terms (xx, yy, zz, xy, xz, yz)
_D_PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def _model(
    x: FloatArray, data: _Data, group: IntArray, layout: Layout, design: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """f_k = |(I + D)^-1 (B_k - b_k)|^2 - (2 q H_k.d + q^2) and its Jacobian (K, p).

    b_k is block k's bias (its group's offset plus the drift and regressor terms). The residual
    against the target |H_k|^2 (block means; d is a unit vector) is then that of
    ``|(I + D)^-1 (B - b)|^2 = |H + q d|^2``. ``design``: :func:`_bias_columns` of the blocks.
    """
    B, Hd = data.B, data.Hd
    b = bias_at_blocks(x, layout, group, data.basis)
    if layout.full:
        M = np.eye(3) + d_matrix(x[layout.d])
        Minv = np.linalg.inv(M)
        u = (B - b) @ Minv.T
        v = u @ Minv.T  # (I + D)^-1 u (M symmetric)
    else:
        u = B - b
        v = u
    f = np.einsum("ki,ki->k", u, u)
    J = np.zeros((B.shape[0], layout.p))
    axis = np.arange(layout.n_bias_terms) % 3
    J[:, : layout.n_bias_terms] = -2.0 * (v[:, axis] * design)
    if layout.full:
        uc, vc = np.ascontiguousarray(u.T), np.ascontiguousarray(v.T)
        d0 = layout.d.start
        for c, (i, j) in enumerate(_D_PAIRS):
            vu = vc[i] * uc[j] if i == j else vc[i] * uc[j] + vc[j] * uc[i]
            J[:, d0 + c] = -2.0 * vu
    if layout.external:
        assert Hd is not None
        q = x[layout.q]
        f = f - (2.0 * q * Hd + q * q)
        J[:, layout.q] = -2.0 * (Hd + q)
    return f, J


def _correlated_variance(r: FloatArray, H2: FloatArray, white_block: FloatArray, p: int) -> float:
    """Correlated error variance s_c^2 (nT^2): post-fit magnitude residual variance minus the
    white-noise part of the block means (never negative)."""
    e2 = r * r / (4.0 * H2)
    total = float(np.sum(e2) / max(r.size - p, 1))
    return max(total - float(np.mean(white_block)), 0.0)


@dataclass(frozen=True)
class _Data:
    """Block means the fit works on."""

    blocks: Blocks
    B: FloatArray  # (K, 3) measured field, magnetometer frame, nT
    H2: FloatArray  # (K,) mean |B_IGRF|^2, nT^2
    target: FloatArray  # (K,) H2 plus the noise variance trace of the block mean
    white_block: FloatArray  # (K,) white-noise variance of a block mean, per axis, nT^2
    white2: float  # white-noise variance per sample, per axis, nT^2
    period_s: float
    Hd: FloatArray | None  # (K,) mean B_IGRF . d (d the dipole axis), nT; None without q
    basis: FloatArray  # (K, c) drift and regressor basis (:class:`calib_core._model_terms.Terms`)


@dataclass(frozen=True)
class _Reduced:
    """The degree-independent reduction of the data: block means (:func:`_reduce`)."""

    blocks: Blocks
    terms: Terms  # drift and regressor basis at degree 0
    period_s: float
    B: FloatArray  # (K, 3) measured field, magnetometer frame, nT
    H2: FloatArray  # (K,) mean |B_IGRF|^2, nT^2
    Hd: FloatArray | None  # (K,) mean B_IGRF . d, nT


def _reduce(ctx: Context) -> _Reduced:
    """Blocks of the usable samples and their means; the reference field at the block rate
    (:meth:`Context.companion_reference`)."""
    tc = ctx.config.twostep
    blocks = ctx.companion_blocks(tc.max_rate_Hz, attitude=False)
    ref = ctx.companion_reference(blocks, attitude=False)
    if not bool(np.all(ref.ok)):  # a reference that is not finite: leave those blocks out
        keep = ref.ok
        blocks, ref = blocks.take(keep, ctx.t), ref.take(keep)
    Hd = None
    if tc.external_field == "ring_current":
        # the axis at the blocks, shared with attitude_ls
        axis = ctx.for_blocks(blocks, "ring axis", lambda: ring_current_axis_by_block(blocks))
        Hd = np.einsum("ki,ki->k", ref.b_eci_nT, axis)
    terms, period_s, b_mean = block_basics(ctx, blocks)
    return _Reduced(
        blocks=blocks,
        terms=terms,
        period_s=period_s,
        B=b_mean,
        H2=ref.h2_nT2,
        Hd=Hd,
    )


def estimate_twostep(ctx: Context) -> EstimateResult:
    """Run ``twostep`` on prepared telemetry (see the module docstring)."""
    cfg = ctx.config
    tc = cfg.twostep
    red = ctx.memo(("twostep", ctx.config_key("twostep")), lambda: _reduce(ctx))
    blocks, period = red.blocks, red.period_s
    terms = red.terms.at_degree(resolved_degree(cfg, "twostep"))
    layout = Layout.for_blocks(
        blocks, cfg.per_mode, tc.full, red.Hd is not None, terms.degree, len(terms.names)
    )
    if len(blocks) < 2:
        prior = layout.prior_sigma(cfg.bias_prior_nT)
        reason = "no usable samples (finite, with ephemeris, magnetorquer off)"
        fit0 = empty_fit("twostep", blocks, layout, period, prior, reason)
        return assemble_result(ctx, fit0, terms)

    noise = ctx.noise_nT
    white2 = float(np.mean(noise**2)) if np.all(np.isfinite(noise)) else 0.0
    white_block = white2 / blocks.count
    data = _Data(
        blocks=blocks,
        B=red.B,
        H2=red.H2,
        target=red.H2 + 3.0 * white_block,  # E|B_mean - b|^2 includes the noise variance trace
        white_block=white_block,
        white2=white2,
        period_s=period,
        Hd=red.Hd,
        basis=terms.basis,
    )
    fit = _fit(data, layout, ctx)
    if not layout.full:
        fit = with_model_check(fit, _fit(data, layout.with_full(), ctx))
    fit.diagnostics["degree_test"] = degree_test(fit, terms)
    fit.reference_max_nT = float(np.sqrt(np.max(red.H2)))
    return assemble_result(ctx, fit, terms)


def _gauss_newton(
    data: _Data,
    layout: Layout,
    group: IntArray,
    x: FloatArray,
    keep: BoolArray,
    prior: FloatArray,
    clip: float,
    design: FloatArray,
) -> tuple[FloatArray, BoolArray, int, bool]:
    """Robust Gauss-Newton from ``x``: (solution, blocks kept, iterations, converged)."""
    H2, target, white_block = data.H2, data.target, data.white_block
    for iterations in range(1, _GN_MAX_ITER + 1):
        f, J = _model(x, data, group, layout, design)
        r = target - f
        s_c2 = _correlated_variance(r[keep], H2[keep], white_block[keep], layout.p)
        var = 4.0 * H2 * (s_c2 + white_block)
        new_keep = robust_keep(r / np.sqrt(var), clip)
        w = new_keep / var
        scale = float(np.sum(w * r * r) / max(int(new_keep.sum()) - layout.p, 1))
        step = solve_x(J, r, w / (scale if scale > 0 else 1.0), prior, prior_mean=-x)
        x = x + step
        small_b = float(np.max(np.abs(step[: layout.n_bias_terms]))) < _GN_TOL_NT
        small_d = not layout.full or float(np.max(np.abs(step[layout.d]))) < 1e-9
        small_d &= not layout.external or abs(float(step[layout.q])) < _GN_TOL_NT
        stable = bool(np.array_equal(new_keep, keep))
        keep = new_keep
        if small_b and small_d and stable:
            return x, keep, iterations, True
    return x, keep, _GN_MAX_ITER, False


def _fit(data: _Data, layout: Layout, ctx: Context) -> Fit:
    """Centred linear step, then robust Gauss-Newton; covariance by batch means.

    The Gauss-Newton fit is repeated once with the prior information scaled by the measured
    correlation inflation (:func:`calib_core._covariance.prior_scale_for`), so that the weak prior
    weighs against the data's real information; this changes only directions the data hardly
    determine.
    """
    cfg = ctx.config
    clip = cfg.twostep.clip_sigma
    prior = layout.prior_sigma(cfg.bias_prior_nT)
    B, H2, target, white_block = data.B, data.H2, data.target, data.white_block
    K = B.shape[0]
    group = layout.group_of(data.blocks.mode)
    design = _bias_columns(layout, group, data.basis)  # the same at every step
    cluster = ctx.batch_ids(data.blocks, data.period_s)

    # start: equal correlated and white error; then the variance model from the residuals
    s_c2 = data.white2 if data.white2 > 0 else 1.0
    w = 1.0 / (4.0 * H2 * (s_c2 + white_block))
    x = _linear_step(data, w, group, layout, cfg.bias_prior_nT)
    keep = np.ones(K, dtype=bool)
    prior_scale = 1.0
    for attempt in range(2):
        x, keep, iterations, converged = _gauss_newton(
            data, layout, group, x, keep, prior / np.sqrt(prior_scale), clip, design
        )
        f, J = _model(x, data, group, layout, design)
        r = target - f
        s_c2 = _correlated_variance(r[keep], H2[keep], white_block[keep], layout.p)
        w = 1.0 / (4.0 * H2 * (s_c2 + white_block))
        cov = batch_covariance(J[keep], r[keep], w[keep], cluster[keep], prior, prior_scale)
        if attempt == 0:
            prior_scale = prior_scale_for(cov, x, prior)
            if prior_scale == 1.0:
                break
    resid_nT = (r / (2.0 * np.sqrt(H2)))[keep]
    diag: dict[str, Any] = {
        "residual": "field magnitude |B_corrected| - |IGRF-14|, block means",
        "gauss_newton_iterations": iterations,
        "converged": converged,
        "prior_scale": prior_scale,
        "clip_sigma": clip,
        "blocks_clipped": int(np.count_nonzero(~keep)),
        "white_noise_nT": float(np.sqrt(data.white2)),
        "correlated_error_nT": float(np.sqrt(s_c2)),
    }
    return Fit(
        method="twostep",
        blocks=data.blocks,
        used=keep,
        layout=layout,
        x=x,
        covariance=cov,
        period_s=data.period_s,
        residual_rms_nT=float(np.sqrt(np.mean(resid_nT**2))) if resid_nT.size else None,
        diagnostics=diag,
        failure=None if converged else f"Gauss-Newton did not converge in {_GN_MAX_ITER} steps",
    )
