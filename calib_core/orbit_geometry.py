"""The ``orbit_geometry`` estimator: model-free bias from orbit geometry (KR 10-0666160).

Each Earth-pointing (LVLH) or Sun-pointing sample is rotated into its mode's transformation
frame; over whole-orbit windows (:mod:`calib_core._orbit_windows`) the field averages to the
reference mean (zero, or IGRF-14 with ``reference_mean: igrf``), so each selected component
gives a row A_w[k] . b(t_w) = y_w[k] - mu_w[k], b(t) a polynomial of ``poly_degree``, solved by
weighted least squares with a weak prior. Magnetometer frame, nT; times Unix s. The steps, the
geometric residual and the field-proportional error: docs/methods_derivations.md,
"orbit_geometry"; the method: docs/methods.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from ._arrays import BoolArray, FloatArray
from ._lsq import LsqSolution, solve_with_prior
from ._model_terms import resolved_degree, wald_f_test
from ._orbit_fp import field_proportional
from ._orbit_harmonics import N_U
from ._orbit_regressors import regressors_report, undetermined_report, window_regressors
from ._orbit_windows import MODES, Rows, Window, find_windows, rows_from
from .context import Context
from .frames import lvlh_rows, sun_pointing_rows
from .igrf import igrf_teme
from .result import BiasPolynomial, EstimateResult, ModeBias
from .sun import sun_unit_teme
from .timeutil import unix_to_iso

AXES = ("x", "y", "z")

# --------------------------------------------------------------------------------------------
# the polynomial least-squares solve


@dataclass
class _TimeBasis:
    t0_unix: float  # the epoch (end of the data used)
    span_s: float
    degree: int

    def phi(self, t_unix: FloatArray) -> FloatArray:
        tau = (np.asarray(t_unix, dtype=np.float64) - self.t0_unix) / self.span_s
        return np.asarray(tau[:, None] ** np.arange(self.degree + 1)[None, :], dtype=np.float64)

    def design(self, rows: Rows) -> FloatArray:
        """(m, 3 (d+1) + 3 n_reg) design matrix; unknowns ordered axis-major: c[axis, j],
        then the normalised regressor coefficients K[r, axis] (body frame)."""
        ph = self.phi(rows.t)
        G = (rows.a[:, :, None] * ph[:, None, :]).reshape(len(rows), -1)
        if rows.h is not None and rows.n_reg:
            GK = (rows.h[:, :, None] * rows.a[:, None, :]).reshape(len(rows), -1)
            G = np.hstack([G, GK])
        return np.asarray(G, dtype=np.float64)

    def per_second(self, c: FloatArray) -> FloatArray:
        """(3, d+1) normalised coefficients -> nT / s**j."""
        return np.asarray(c / self.span_s ** np.arange(self.degree + 1)[None, :], dtype=np.float64)


@dataclass
class _Solve:
    sol: LsqSolution
    rows: Rows
    scatter_nT: dict[tuple[str, int], float]
    coeffs_body: FloatArray  # (3, d+1) normalised
    bias_body: FloatArray  # (3,) at the epoch
    cov_body: FloatArray  # (3, 3) at the epoch (statistical)
    geo_body: FloatArray  # (3,) bias the IGRF-only field would produce (zero reference only)
    #: (3,) bias shift the fitted field-proportional error would produce (systematic)
    sys_body: FloatArray


def _student_factor(dof: int) -> float:
    """Ratio of the Student-t to the normal 1-sigma quantile: honest sigma from few windows."""
    return float(stats.t.ppf(0.8413447460685429, dof))


def _solve(
    rows: Rows,
    basis: _TimeBasis,
    ctx: Context,
    windows: list[Window],
    reference_igrf: bool,
) -> _Solve:
    """Weighted LS with iteratively estimated per-row-type scatter."""
    n_poly = 3 * (basis.degree + 1)
    p = n_poly + 3 * rows.n_reg
    prior = ctx.config.bias_prior_nT
    G = basis.design(rows)
    rhs = rows.y - rows.mu if reference_igrf else rows.y.copy()
    types = rows.types()
    weights = np.ones(len(rows))
    scatter: dict[tuple[str, int], float] = {}
    sol = solve_with_prior(G, rhs, weights, prior) if len(rows) else _empty(p, prior)
    for _ in range(3):
        if not len(rows):
            break
        resid = rhs - G @ sol.x
        for mode, comp in types:
            sel = rows.of_type(mode, comp)
            n_k = int(sel.sum())
            dof = n_k - (basis.degree + 1) - rows.n_reg_fitted
            if dof >= 1:
                s = float(np.sqrt(np.sum(resid[sel] ** 2) / dof)) * _student_factor(dof)
                s = max(s, _noise_floor(ctx, windows, rows, sel))
            else:
                s = _fallback_scatter(ctx, windows, rows, sel, sol.x, basis, reference_igrf)
            scatter[(mode, comp)] = s
            weights[sel] = 1.0 / s**2
        sol = solve_with_prior(G, rhs, weights, prior)
    c = sol.x[:n_poly].reshape(3, basis.degree + 1)
    # the epoch is t0 (tau = 0): the bias is the j = 0 coefficient of each axis
    pick = np.arange(3) * (basis.degree + 1)
    cov_b = sol.cov[np.ix_(pick, pick)]
    geo = sol.gain[pick] @ rows.mu if len(rows) else np.zeros(3)
    sys_b = sol.gain[pick] @ rows.e if (len(rows) and rows.e is not None) else np.zeros(3)
    return _Solve(
        sol=sol,
        rows=rows,
        scatter_nT=scatter,
        coeffs_body=c,
        bias_body=c[:, 0].copy(),
        cov_body=cov_b,
        geo_body=np.asarray(geo, dtype=np.float64),
        sys_body=np.asarray(sys_b, dtype=np.float64),
    )


def _empty(p: int, prior: float) -> LsqSolution:
    return LsqSolution(x=np.zeros(p), cov=np.eye(p) * prior**2, gain=np.zeros((p, 0)))


def _noise_floor(ctx: Context, windows: list[Window], rows: Rows, sel: BoolArray) -> float:
    """White-noise floor of a window mean: a scatter below it is chance, not information."""
    n = np.array([windows[int(i)].samples for i in rows.window[sel]], dtype=np.float64)
    noise = float(np.nanmax(ctx.noise_nT)) if np.any(np.isfinite(ctx.noise_nT)) else 0.0
    return noise / float(np.sqrt(max(float(np.mean(n)), 1.0)))


def _fallback_scatter(
    ctx: Context,
    windows: list[Window],
    rows: Rows,
    sel: BoolArray,
    x: FloatArray,
    basis: _TimeBasis,
    reference_igrf: bool,
) -> float:
    """Per-window error when too few windows to measure it: the sample-level RMS of the row's
    residual, i.e. errors assumed fully correlated within a window (conservative)."""
    c = x[: 3 * (basis.degree + 1)].reshape(3, basis.degree + 1)
    vals: list[FloatArray] = []
    for wi, comp in zip(rows.window[sel], rows.comp[sel], strict=True):
        w = windows[int(wi)]
        idx = w.sample_index
        if idx.size == 0:
            continue
        # geometry of this window's samples only (not the full-rate caches of the context)
        r_km, v_km_s, t = ctx.r_km[idx], ctx.v_km_s[idx], ctx.t[idx]
        if w.mode == "earth":
            frame = lvlh_rows(r_km, v_km_s)
        else:
            frame = sun_pointing_rows(r_km, v_km_s, sun_unit_teme(t))
        # row `comp` of T = frame @ attitude.T
        T = np.einsum("nj,nkj->nk", frame[:, comp, :], ctx.attitude_rows_at(idx))
        b_t = basis.phi(t) @ c.T  # (n, 3) body bias model
        r = np.einsum("nk,nk->n", T, ctx.b_body_nT[idx] - b_t)
        if reference_igrf:
            r = r - np.einsum("nk,nk->n", frame[:, comp, :], igrf_teme(r_km, t))
        vals.append(r)
    if not vals:
        return float(ctx.config.bias_prior_nT)
    allr = np.concatenate(vals)
    return float(np.sqrt(np.mean(allr**2)))


def _geometric_row_residual(rows: Rows, basis: _TimeBasis) -> dict[tuple[str, int], float]:
    """Each row type's own geometric residual, aggregated over its windows as the estimate is
    (the polynomial fit of the IGRF-only window means, evaluated at the epoch)."""
    out: dict[tuple[str, int], float] = {}
    for mode, comp in rows.types():
        sel = rows.of_type(mode, comp)
        ph = basis.phi(rows.t[sel])
        if ph.shape[0] < basis.degree + 1:
            out[(mode, comp)] = float("inf")
            continue
        coef, *_ = np.linalg.lstsq(ph, rows.mu[sel], rcond=None)
        out[(mode, comp)] = float(coef[0])
    return out


# --------------------------------------------------------------------------------------------
# the estimator


@dataclass
class _AxisSummary:
    bias: FloatArray
    sigma: FloatArray
    valid: BoolArray
    geo: FloatArray
    coeffs: FloatArray  # (3, d+1) per second, magnetometer frame


def _summarise(
    keep: _Solve | None,
    full: _Solve | None,
    basis: _TimeBasis,
    ctx: Context,
    reference_igrf: bool,
    has_windows: bool,
    extra_sigma_keep: FloatArray,
) -> _AxisSummary:
    M = ctx.mount  # v_body = M v_mag  =>  v_mag = M.T v_body
    cfg = ctx.config
    max_geo = cfg.orbit_geometry.max_geometric_residual_nT
    prior = cfg.bias_prior_nT
    nan3 = np.full(3, prior)

    def mag(s: _Solve | None) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        if s is None:
            return np.zeros(3), nan3.copy(), np.zeros(3), np.zeros((3, basis.degree + 1))
        b = M.T @ s.bias_body
        cov = M.T @ s.cov_body @ M
        geo = M.T @ s.geo_body
        sig2 = np.clip(np.diag(cov), 0, None)
        sig2 = sig2 + (cfg.model_error_nT**2 if reference_igrf else geo**2)
        sig2 = sig2 + (M.T @ s.sys_body) ** 2  # field-proportional errors (scale, alignment)
        coeffs = M.T @ basis.per_second(s.coeffs_body)
        return b, np.sqrt(sig2), geo, coeffs

    bk, sk, gk, ck = mag(keep)
    sk = np.sqrt(sk**2 + extra_sigma_keep**2)
    bf, sf, gf, cf = mag(full)
    valid = (sk <= cfg.max_sigma_nT) & np.full(3, has_windows and keep is not None)
    if not reference_igrf:
        valid &= np.abs(gk) <= max_geo
    bias = np.where(valid, bk, bf)
    sigma = np.where(valid, sk, sf)
    geo = np.where(valid, gk, gf)
    coeffs = np.where(valid[:, None], ck, cf)
    return _AxisSummary(bias=bias, sigma=sigma, valid=valid, geo=geo, coeffs=coeffs)


def _estimate_rows(
    rows: Rows, windows: list[Window], ctx: Context, basis: _TimeBasis
) -> tuple[_AxisSummary, dict[str, Any]]:
    og = ctx.config.orbit_geometry
    igrf = og.reference_mean == "igrf"
    row_geo = _geometric_row_residual(rows, basis) if len(rows) else {}
    if igrf:
        kept_types = set(rows.types())
    else:
        kept_types = {k for k, g in row_geo.items() if abs(g) <= og.max_geometric_residual_nT}
    keep_mask = np.array(
        [(str(m), int(c)) in kept_types for m, c in zip(rows.mode, rows.comp, strict=True)],
        dtype=bool,
    ).reshape(-1)
    full = _solve(rows, basis, ctx, windows, igrf) if len(rows) else None
    if bool(np.all(keep_mask)):
        keep = full
    else:
        kept_rows = rows.subset(keep_mask)
        keep = _solve(kept_rows, basis, ctx, windows, igrf) if len(kept_rows) else None
    order = _model_order_check(keep, basis, ctx, windows, igrf)
    degree_test = _degree_test(keep, basis)
    extra = np.asarray(order.pop("_extra_sigma"), dtype=np.float64)
    summary = _summarise(keep, full, basis, ctx, igrf, bool(windows), extra)
    diag_rows: dict[str, Any] = {}
    for mode, comp in rows.types():
        n_k = int(rows.of_type(mode, comp).sum())
        src = keep if (mode, comp) in kept_types else full
        diag_rows.setdefault(mode, {})[AXES[comp]] = {
            "windows": n_k,
            "kept": (mode, comp) in kept_types,
            "geometric_residual_nT": None
            if igrf
            else (None if not np.isfinite(row_geo[(mode, comp)]) else row_geo[(mode, comp)]),
            "scatter_nT": None if src is None else src.scatter_nT.get((mode, comp)),
        }
    shift = None if keep is None else [float(x) for x in ctx.mount.T @ keep.sys_body]
    n_poly = 3 * (basis.degree + 1)
    return summary, {
        "_regressors": None
        if keep is None or not rows.n_reg
        else (keep.sol.x[n_poly:].reshape(-1, 3), keep.sol.cov[n_poly:, n_poly:]),
        "rows": diag_rows,
        "model_order": order,
        "degree_test": degree_test,
        "field_proportional_shift_nT": shift,
    }


def _model_order_check(
    keep: _Solve | None,
    basis: _TimeBasis,
    ctx: Context,
    windows: list[Window],
    reference_igrf: bool,
) -> dict[str, Any]:
    """Lack-of-fit test: refit with one more polynomial degree; where the bias at the epoch
    changes significantly (> 3 sigma of the difference) on any axis, the chosen degree does not
    describe the data (e.g. a constant fitted to a drifting bias) and each axis's change is
    added to its sigma."""
    none: dict[str, Any] = {"_extra_sigma": np.zeros(3), "checked": False}
    if keep is None or basis.degree >= 5:
        return none
    rows = keep.rows
    d1 = basis.degree + 1
    if any(int(rows.of_type(m, c).sum()) - (d1 + 1) < 1 for m, c in rows.types()):
        return none
    higher = _TimeBasis(basis.t0_unix, basis.span_s, d1)
    alt = _solve(rows, higher, ctx, windows, reference_igrf)
    M = ctx.mount
    diff = M.T @ (alt.bias_body - keep.bias_body)
    var = np.diag(M.T @ (alt.cov_body - keep.cov_body) @ M)
    sd = np.sqrt(np.clip(var, 0.0, None))
    significant = np.abs(diff) > 3.0 * sd
    return {
        # one significant axis shows the degree is too low: every axis then gets its change
        "_extra_sigma": np.abs(diff) if bool(significant.any()) else np.zeros(3),
        "checked": True,
        "degree_tested": d1,
        "difference_nT": [float(x) for x in diff],
        "significant": [bool(x) for x in significant],
    }


def _degree_test(keep: _Solve | None, basis: _TimeBasis) -> dict[str, Any]:
    """Wald F-test that the highest-degree coefficients (3 axes) are zero (``"auto"``)."""
    d = basis.degree
    if keep is None or d < 1:
        return wald_f_test(np.zeros(0), np.zeros((0, 0)), np.zeros(0, dtype=np.intp), 1)
    idx = np.arange(3) * (d + 1) + d
    dof = max(len(keep.rows) - 3 * (d + 1), 1)
    return wald_f_test(keep.sol.x, keep.sol.cov, idx, dof)


def estimate_orbit_geometry(ctx: Context) -> EstimateResult:
    """Run ``orbit_geometry`` on prepared telemetry (see the module docstring)."""
    cfg = ctx.config
    og = cfg.orbit_geometry
    igrf = og.reference_mean == "igrf"
    gains = og.gain_table
    degree = resolved_degree(cfg, "orbit_geometry")
    # windows, rows, the field-proportional fit (degree <= 1) and the window regressors are
    # made once for all degrees
    key = ("orbit_geometry", ctx.config_key("orbit_geometry"))
    windows = ctx.memo((*key, "windows"), lambda: find_windows(ctx))
    rows0 = ctx.memo((*key, "rows"), lambda: rows_from(windows, gains))
    fp = (*key, max(degree, 1))
    e, fp_diag = ctx.memo(fp, lambda: field_proportional(ctx, windows, rows0, degree))
    reg = ctx.memo((*key, "regressors"), lambda: window_regressors(ctx, windows, rows0))
    rows = dataclasses.replace(rows0, e=e, h=None if reg is None else reg.u)

    used_windows, used_idx = ctx.memo((*key, "used"), lambda: _used(ctx, windows, rows0))
    if used_windows:
        valid_from = min(w.start_unix for w in used_windows)
        valid_to = max(w.end_unix for w in used_windows)
    else:
        valid_from, valid_to = float(ctx.t[0]), float(ctx.t[-1])
    period = _median_window_length(windows)
    basis = _TimeBasis(
        t0_unix=valid_to, span_s=max(valid_to - valid_from, period, 1.0), degree=degree
    )

    summary, diag_main = _estimate_rows(rows, windows, ctx, basis)
    k_fit = diag_main.pop("_regressors")

    per_mode: dict[str, ModeBias] | None = None
    if cfg.per_mode:
        per_mode, summary = _per_mode(rows, windows, ctx, basis, summary)

    poly = BiasPolynomial(degree, summary.coeffs, basis.t0_unix)
    result = EstimateResult(
        method="orbit_geometry",
        bias_nT=summary.bias,
        sigma_nT=summary.sigma,
        valid_axes=summary.valid,
        valid_from_unix=valid_from,
        valid_to_unix=valid_to,
        samples_used=int(used_idx.size),
        samples_rejected=int(np.count_nonzero(~ctx.usable_without_torquer)),
        samples_total=ctx.n,
        windows=len(used_windows),
        config=cfg.to_dict(),
        geometric_residual_nT=None if igrf else summary.geo,
        per_mode=per_mode,
        poly=poly,
    )
    rms_idx, rms_ref = ctx.memo((*key, "rms_reference"), lambda: _rms_reference(ctx, used_idx))
    result.residual_rms_nT = _residual_rms(ctx, result, rms_idx, rms_ref)
    result.diagnostics = {
        **diag_main,
        "window_list": _window_list(used_windows),
        "orbit_harmonics": _harmonics_diag(windows),
        "field_proportional": fp_diag,
        "orbit_period_s": period,
        "attitude": "quaternions" if ctx.tm.has_quaternions else "nominal",
        "ephemeris": ctx.ephemeris_kinds,
        "reference_mean": og.reference_mean,
    }
    if reg is not None and k_fit is not None:
        result.regressors = regressors_report(ctx, reg, k_fit[0], k_fit[1], bool(used_windows))
        if cfg.mtq == "regress":
            result.diagnostics["regressors"] = {"mtq": "torquer samples excluded from windows"}
    elif cfg.regressors:  # no window or no kept row: nothing to fit K on
        result.regressors = undetermined_report(
            ctx, "no window row determines the bias, so none determines K"
        )
    if not used_windows:
        result.diagnostics["reason"] = (
            "no whole orbit inside a contiguous single-mode stretch with selected gains"
        )
    return result


def _window_list(windows: list[Window]) -> list[dict[str, Any]]:
    return [
        {
            "mode": w.mode,
            "start": unix_to_iso(w.start_unix),
            "end": unix_to_iso(w.end_unix),
            "samples": w.samples,
            "coverage": w.coverage,
        }
        for w in windows
    ]


def _harmonics_diag(windows: list[Window]) -> dict[str, Any]:
    """Per mode: whether the orbit-frame harmonics were subtracted (docs/methods.md)."""
    out: dict[str, Any] = {}
    for mode in sorted({w.mode for w in windows}):
        fit = next((w.harmonic for w in windows if w.mode == mode and w.harmonic), None)
        out[mode] = {
            "used": fit is not None,
            "harmonics_u_lambda": None if fit is None else [N_U, fit.m_lambda],
            "variance_inflation": None if fit is None else fit.variance_inflation,
            "grid_points": None if fit is None else int(fit.index.size),
        }
    return out


def _per_mode(
    rows: Rows, windows: list[Window], ctx: Context, basis: _TimeBasis, summary: _AxisSummary
) -> tuple[dict[str, ModeBias], _AxisSummary]:
    """One bias per mode, and the common bias as their time-weighted mean (the summary is kept
    when no mode has rows)."""
    per_mode: dict[str, ModeBias] = {}
    weights: dict[str, float] = {}
    for mode in MODES:
        sel = np.asarray(rows.mode == mode, dtype=bool)
        if not np.any(sel):
            continue
        mwins = [w for w in windows if w.mode == mode]
        s_mode, _ = _estimate_rows(rows.subset(sel), windows, ctx, basis)
        per_mode[mode] = ModeBias(
            bias_nT=s_mode.bias,
            sigma_nT=s_mode.sigma,
            valid_axes=s_mode.valid,
            poly=BiasPolynomial(basis.degree, s_mode.coeffs, basis.t0_unix),
        )
        weights[mode] = sum(w.end_unix - w.start_unix for w in mwins)
    if per_mode:
        total = sum(weights.values())
        bias = sum(weights[m] / total * per_mode[m].bias_nT for m in per_mode)
        sig = np.sqrt(sum((weights[m] / total * per_mode[m].sigma_nT) ** 2 for m in per_mode))
        valid = np.logical_and.reduce([per_mode[m].valid_axes for m in per_mode])
        coeffs = sum(weights[m] / total * _poly_coeffs(per_mode[m]) for m in per_mode)
        summary = _AxisSummary(
            bias=np.asarray(bias, dtype=np.float64),
            sigma=np.asarray(sig, dtype=np.float64),
            valid=np.asarray(valid, dtype=bool),
            geo=summary.geo,
            coeffs=np.asarray(coeffs, dtype=np.float64),
        )
    return per_mode, summary


def _poly_coeffs(mb: ModeBias) -> FloatArray:
    assert mb.poly is not None
    return mb.poly.coefficients_nT


def _median_window_length(windows: list[Window]) -> float:
    if not windows:
        return 0.0
    return float(np.median([w.end_unix - w.start_unix for w in windows]))


#: at most this many samples enter the residual RMS (an evenly spread subset of those used)
_RMS_SAMPLES = 20_000


def _used(ctx: Context, windows: list[Window], rows: Rows) -> tuple[list[Window], NDArray[np.intp]]:
    """The windows that give a row, and their samples (sorted indices)."""
    used_windows = [w for i, w in enumerate(windows) if np.any(rows.window == i)]
    used_mask = np.zeros(ctx.n, dtype=bool)
    for w in used_windows:
        used_mask[w.sample_index] = True
    return used_windows, np.flatnonzero(used_mask)


def _rms_reference(ctx: Context, idx: NDArray[np.intp]) -> tuple[NDArray[np.intp], FloatArray]:
    """The samples of the residual RMS (an evenly spread subset of ``idx``) and IGRF-14 in the
    magnetometer frame at them (the same for every degree)."""
    if idx.size > _RMS_SAMPLES:
        idx = idx[:: int(np.ceil(idx.size / _RMS_SAMPLES))]
    return idx, ctx.b_ref_mag_at(idx) if idx.size else np.zeros((0, 3))


def _residual_rms(
    ctx: Context, result: EstimateResult, idx: NDArray[np.intp], b_ref: FloatArray
) -> float | None:
    """RMS (nT, per component) of the corrected samples against IGRF-14 (``b_ref`` at the
    samples ``idx``, of those used)."""
    if idx.size == 0:
        return None
    corr = result.correction_nT(ctx.t[idx], ctx.tm.mode[idx])
    resid = ctx.tm.b_nT[idx] - corr - b_ref
    good = np.isfinite(resid).all(axis=1)
    if not np.any(good):
        return None
    return float(np.sqrt(np.mean(resid[good] ** 2)))
