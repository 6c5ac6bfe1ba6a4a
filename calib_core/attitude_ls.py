"""The ``attitude_ls`` estimator: bias (and scale) by linear least squares with known attitude.

Model, magnetometer frame, nT::

    B_mag(t) = (I + D) mount^T A(t) (B_ref(t) + q d(t)) + b + eps(t)

with A(t) the ECI-to-body rotation from the pass's quaternions, B_ref the IGRF-14 field at the
ephemeris (ECI), ``mount`` the magnetometer-to-body rotation, b the bias, D the symmetric
scale/non-orthogonality matrix (``full: true``) and q the ring-current field along the dipole
axis d (``external_field``). Solved by iteratively reweighted least squares on block means
(:mod:`calib_core._blocks`) with the batch-means covariance (:mod:`calib_core._covariance`).
Robustness, weights and the model check: docs/methods_derivations.md, "attitude_ls".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._arrays import BoolArray, FloatArray
from ._assemble import assemble_result
from ._blocks import Blocks, block_rate
from ._companion import Fit, Layout, d_matrix, empty_fit, robust_keep, with_model_check
from ._covariance import batch_covariance, prior_scale_for
from ._lsq import solve_x
from ._model_terms import Terms, bias_design, block_basics, degree_test, resolved_degree
from ._ring_current import ring_current_axis_by_block
from .context import Context, EstimationInputError
from .frames import matvec
from .result import EstimateResult

IntArray = NDArray[np.intp]

_MAX_ITER = 20
#: with D and q together, iterate until q changes by less than this (nT)
_Q_TOL_NT = 1e-4


@dataclass(frozen=True)
class _Cols:
    """Per-block columns besides the reference field: the bias basis (drift, regressors) and the
    rate of the reference field (nT/s, for the time shift; None without)."""

    group: IntArray  # (K,) bias group of each block
    basis: FloatArray  # (K, c), :class:`calib_core._model_terms.Terms`
    rdot: FloatArray | None  # (K, 3)


def _design(R: FloatArray, Rd: FloatArray | None, cols: _Cols, layout: Layout) -> FloatArray:
    """(3 K, p) design matrix, rows ordered block-major (x, y, z of block 0, then block 1...).

    ``R`` (K, 3) multiplies D's terms; ``Rd`` (K, 3), mount^T A d, is the column of q; the
    time shift's column is dR/dt (the product D dt dR/dt, below 0.01 nT, is neglected).
    """
    K = R.shape[0]
    G = np.zeros((K, 3, layout.p))
    G[:, :, : layout.n_bias_terms] = bias_design(layout, cols.group, cols.basis)
    if layout.time_shift:
        assert cols.rdot is not None
        G[:, :, layout.dt] = cols.rdot
    if layout.external:
        assert Rd is not None
        G[:, :, layout.q] = Rd
    _set_reference_columns(G, R, layout)
    return G.reshape(3 * K, layout.p)


def _set_reference_columns(G: FloatArray, R: FloatArray, layout: Layout) -> None:
    """Fill the columns of D and omega of ``G`` (K, 3, p) in place from the reference ``R``."""
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    if layout.full:
        d0 = layout.d.start
        # D terms (xx, yy, zz, xy, xz, yz): (D R)_x = Dxx x + Dxy y + Dxz z, etc.
        G[:, 0, d0 + 0] = x
        G[:, 0, d0 + 3] = y
        G[:, 0, d0 + 4] = z
        G[:, 1, d0 + 1] = y
        G[:, 1, d0 + 3] = x
        G[:, 1, d0 + 5] = z
        G[:, 2, d0 + 2] = z
        G[:, 2, d0 + 4] = x
        G[:, 2, d0 + 5] = y
    if layout.rotation:
        w0 = layout.omega.start
        # omega x R = (wy z - wz y, wz x - wx z, wx y - wy x)
        G[:, 0, w0 + 1] = z
        G[:, 0, w0 + 2] = -y
        G[:, 1, w0 + 2] = x
        G[:, 1, w0 + 0] = -z
        G[:, 2, w0 + 0] = y
        G[:, 2, w0 + 1] = -x


@dataclass(frozen=True)
class _Reduced:
    """The degree-independent reduction of the data: block means (:func:`_reduce`)."""

    blocks: Blocks
    terms: Terms  # drift and regressor basis at degree 0
    period_s: float
    B: FloatArray  # (K, 3) measured field, magnetometer frame, nT
    R: FloatArray  # (K, 3) mount^T A B_IGRF, nT
    Rd: FloatArray | None  # (K, 3) mount^T A d (ring-current axis)
    rdot: FloatArray | None  # (K, 3) dR/dt, nT/s (time shift)
    reference_max_nT: float  # largest block mean |B_IGRF|


def _reduce(ctx: Context) -> _Reduced:
    """Blocks of the usable samples with attitude and their means; the reference field, its
    rotation and the ring-current axis at the block rate (:meth:`Context.companion_reference`)."""
    ac = ctx.config.attitude_ls
    blocks = ctx.companion_blocks(ac.max_rate_Hz, attitude=True)
    ref = ctx.companion_reference(blocks, attitude=True)
    if not bool(np.all(ref.ok)):  # a reference that is not finite: leave those blocks out
        keep = ref.ok
        blocks, ref = blocks.take(keep, ctx.t), ref.take(keep)
    assert ref.rows is not None and ref.b_body_nT is not None
    R = ref.b_body_nT @ ctx.mount  # v_mag = mount^T v_body
    Rd = None
    if ac.external_field == "ring_current":
        # the axis at the blocks, shared with twostep
        axis = ctx.for_blocks(blocks, "ring axis", lambda: ring_current_axis_by_block(blocks))
        Rd = matvec(ref.rows, axis) @ ctx.mount
    terms, period_s, b_mean = block_basics(ctx, blocks)
    return _Reduced(
        blocks=blocks,
        terms=terms,
        period_s=period_s,
        B=b_mean,
        R=R,
        Rd=Rd,
        rdot=block_rate(R, blocks) if ac.time_shift else None,
        reference_max_nT=float(np.sqrt(np.max(ref.h2_nT2))) if len(blocks) else 0.0,
    )


def estimate_attitude_ls(ctx: Context) -> EstimateResult:
    """Run ``attitude_ls`` on prepared telemetry (see the module docstring)."""
    if not ctx.tm.has_quaternions:
        raise EstimationInputError(
            "attitude_ls needs attitude quaternions (qw, qx, qy, qz columns) in the passes"
        )
    cfg = ctx.config
    ac = cfg.attitude_ls
    red = ctx.memo(("attitude_ls", ctx.config_key("attitude_ls")), lambda: _reduce(ctx))
    blocks, period = red.blocks, red.period_s
    terms = red.terms.at_degree(resolved_degree(cfg, "attitude_ls"))
    layout = Layout.for_blocks(
        blocks,
        cfg.per_mode,
        ac.full,
        red.Rd is not None,
        terms.degree,
        len(terms.names),
        ac.time_shift,
    )
    if len(blocks) < 2:
        prior = layout.prior_sigma(cfg.bias_prior_nT)
        reason = "no usable samples (finite, with ephemeris and attitude, magnetorquer off)"
        fit0 = empty_fit("attitude_ls", blocks, layout, period, prior, reason)
        return assemble_result(ctx, fit0, terms)

    noise = ctx.noise_nT
    white2 = noise**2 if np.all(np.isfinite(noise)) else np.zeros(3)
    B, R, Rd, rdot = red.B, red.R, red.Rd, red.rdot
    cols = _Cols(group=layout.group_of(blocks.mode), basis=terms.basis, rdot=rdot)
    fit = _fit(blocks, B, R, Rd, white2, period, layout, ctx, cols)
    if not layout.full:
        check = layout.with_full(rotation=True)  # scale, non-orthogonality and misalignment
        fit = with_model_check(fit, _fit(blocks, B, R, Rd, white2, period, check, ctx, cols))
    fit.diagnostics["degree_test"] = degree_test(fit, terms)
    fit.reference_max_nT = red.reference_max_nT
    if rdot is not None:
        fit.diagnostics["field_rate_rms_nT_s"] = float(np.sqrt(np.mean(rdot**2)))
    rate_max = float(np.max(np.linalg.norm(rdot, axis=1))) if rdot is not None else 0.0
    return assemble_result(ctx, fit, terms, rate_max)


@dataclass
class _Irls:
    """State of the iteratively reweighted fit."""

    x: FloatArray  # (p,) solution
    keep: BoolArray  # (K,) blocks kept
    s2: FloatArray  # (3,) correlated error variance per axis, nT^2
    G: FloatArray  # (3 K, p) design at the solution
    iterations: int


def _irls(
    y: FloatArray,
    R: FloatArray,
    Rd: FloatArray | None,
    cols: _Cols,
    layout: Layout,
    white_block: FloatArray,
    start: _Irls,
    prior: FloatArray,
    clip: float,
) -> _Irls:
    """Iteratively reweighted least squares with hard rejection, from ``start``.

    With both D and q the model has the product D q Rd (< 1 nT): D's columns use the
    reference ``R + q Rd`` of the previous iteration, which converges to the exact model.
    """
    K = R.shape[0]
    bilinear = layout.full and layout.external
    x, keep, s2, G = start.x, start.keep, start.s2, start.G
    if bilinear:
        G = G.copy()  # its D columns are updated in place below
    iterations = 0
    for iterations in range(1, _MAX_ITER + 1):  # noqa: B007
        var = s2[None, :] + white_block
        w = (1.0 / var) * keep[:, None]
        q_before = float(x[layout.q]) if bilinear else 0.0
        x = solve_x(G, y, w.reshape(-1), prior)
        r = (y - G @ x).reshape(K, 3)
        s2 = _correlated_variance(r[keep], white_block[keep], layout.p)
        new_keep = robust_keep(r / np.sqrt(s2[None, :] + white_block), clip)
        settled = True
        if bilinear:
            assert Rd is not None
            q = float(x[layout.q])
            settled = abs(q - q_before) < _Q_TOL_NT
            _set_reference_columns(G.reshape(K, 3, layout.p), R + q * Rd, layout)
        if np.array_equal(new_keep, keep) and settled:
            break
        keep = new_keep
    return _Irls(x=x, keep=keep, s2=s2, G=G, iterations=iterations)


def _fit(
    blocks: Blocks,
    B: FloatArray,
    R: FloatArray,
    Rd: FloatArray | None,
    white2: FloatArray,
    period_s: float,
    layout: Layout,
    ctx: Context,
    cols: _Cols,
) -> Fit:
    """Iteratively reweighted linear least squares; covariance by batch means.

    The fit is repeated once with the prior information scaled by the measured correlation
    inflation (:func:`calib_core._covariance.prior_scale_for`), so that the weak prior weighs
    against the data's real information; this changes only directions the data hardly
    determine.
    """
    cfg = ctx.config
    clip = cfg.attitude_ls.clip_sigma
    prior = layout.prior_sigma(cfg.bias_prior_nT)
    K = B.shape[0]
    y = (B - R).reshape(-1)
    white_block = white2[None, :] / blocks.count[:, None]  # (K, 3)
    cluster = np.repeat(ctx.batch_ids(blocks, period_s), 3)
    state = _Irls(
        x=np.zeros(layout.p),
        keep=np.ones(K, dtype=bool),
        s2=np.maximum(white2, 1.0),  # correlated error variance per axis, first guess
        G=_design(R, Rd, cols, layout),
        iterations=0,
    )
    prior_scale = 1.0
    for attempt in range(2):
        state = _irls(
            y, R, Rd, cols, layout, white_block, state, prior / np.sqrt(prior_scale), clip
        )
        x, keep, s2 = state.x, state.keep, state.s2
        var = s2[None, :] + white_block
        w = ((1.0 / var) * keep[:, None]).reshape(-1)
        r = y - state.G @ x
        J = state.G
        if layout.full and layout.external:
            assert Rd is not None
            # the Jacobian of the product term: d/dq of (I + D) q Rd
            J3 = J.reshape(K, 3, layout.p).copy()
            J3[:, :, layout.q] = Rd + Rd @ d_matrix(x[layout.d]).T
            J = J3.reshape(3 * K, layout.p)
        rows = np.repeat(keep, 3)
        cov = batch_covariance(J[rows], r[rows], w[rows], cluster[rows], prior, prior_scale)
        if attempt == 0:
            prior_scale = prior_scale_for(cov, x, prior)
            if prior_scale == 1.0:
                break
    iterations = state.iterations
    rk = r.reshape(K, 3)[keep]
    diag: dict[str, Any] = {
        "residual": "per component, B_corrected - (I + D) mount^T A B_IGRF, block means",
        "irls_iterations": iterations,
        "prior_scale": prior_scale,
        "clip_sigma": clip,
        "blocks_clipped": int(np.count_nonzero(~keep)),
        "white_noise_nT": np.sqrt(white2).tolist(),
        "correlated_error_nT": np.sqrt(s2).tolist(),
    }
    return Fit(
        method="attitude_ls",
        blocks=blocks,
        used=keep,
        layout=layout,
        x=x,
        covariance=cov,
        period_s=period_s,
        residual_rms_nT=float(np.sqrt(np.mean(rk**2))) if rk.size else None,
        diagnostics=diag,
    )


def _correlated_variance(r: FloatArray, white_block: FloatArray, p: int) -> FloatArray:
    """Per-axis correlated error variance (nT^2): residual variance minus the white part."""
    m = r.shape[0]
    total = np.sum(r * r, axis=0) / max(m - p / 3.0, 1.0)
    return np.asarray(np.maximum(total - np.mean(white_block, axis=0), 1e-6), dtype=np.float64)
