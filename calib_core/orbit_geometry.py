"""The ``orbit_geometry`` estimator (KR 10-0666160; method.md §3).

Model-free bias estimation from orbit geometry:

1. each sample of an Earth-pointing (EP) or Sun-pointing (SP) stretch is rotated from the body
   frame into its mode's transformation frame T(t) (EP: LVLH, x along-track, y = -orbit normal,
   z nadir; SP: z = -Sun, x = unit(n x z), y = z x x), using the measured attitude when the pass
   has quaternions, else the nominal attitude (for which T = I);
2. windows are whole orbits (the in-plane orbit angle advances by exactly 2 pi) inside
   contiguous single-mode stretches; magnetorquer-flagged samples are excluded, a gap longer
   than ``max_gap_s`` splits a stretch, a stretch shorter than one orbit gives no window;
3. per window w: A_w = <D T>, y_w = <D T B>, mu_w = <D T B_ref> (``reference_mean: igrf``) or 0,
   with <.> the time average over the window (trapezoid rule with the window ends interpolated
   at the exact orbit phase; EP averages are weighted by speed, so that the along-track average
   is the line integral of B, which is zero for a curl-free field over a closed loop);
4. every selected row k gives A_w[k] . b(t_w) = y_w[k] - mu_w[k], b(t) a polynomial of degree
   ``poly_degree`` in time; b is the weighted least-squares solution (weights from the scatter
   of each row's windows, a weak prior bounds directions the data do not determine);
5. the geometric residual is the same estimator applied to the IGRF-14 field alone along the
   same samples: with ``reference_mean: zero`` a row whose own residual (aggregated over its
   windows as the estimate is) exceeds ``max_geometric_residual_nT`` is dropped before the
   solve, and every axis's sigma includes the geometric residual of the rows that determine it.
6. errors proportional to the field (scale, non-orthogonality, misalignment) do not average
   out and do not scatter between windows: a full 3x3 D_hat fitted to B_m - B_IGRF on a
   subset of the window samples, put through the same solve, gives the bias shift they cause,
   which every axis's sigma includes (:func:`_field_proportional`).

An axis is valid only if its sigma is at most ``max_sigma_nT`` and its geometric residual at
most ``max_geometric_residual_nT``. Invalid axes carry, for information, the value of the solve
over all selected rows (nothing dropped); they are never applied.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from ._lsq import LsqSolution, solve_with_prior
from ._ring_current import ring_current_axis_teme
from .constants import TWO_PI
from .context import Context
from .ephemeris import orbit_phase_rad
from .frames import lvlh_rows, matvec, quat_to_rows_body_to_eci, sun_pointing_rows
from .igrf import igrf_teme
from .result import BiasPolynomial, EstimateResult, ModeBias
from .sun import sun_unit_teme
from .timeutil import unix_to_iso

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

MODES = ("earth", "sun")
AXES = ("x", "y", "z")


@dataclass
class Window:
    mode: str
    start_unix: float
    end_unix: float
    mid_unix: float  # weighted centroid time
    samples: int
    A: FloatArray  # (3, 3) mean of T (body -> frame)
    y: FloatArray  # (3,) mean of T @ B_body
    mu: FloatArray  # (3,) mean of T @ B_ref_body (frame components of IGRF)
    sample_index: NDArray[np.intp]  # usable samples inside the window


@dataclass
class _Rows:
    """Row equations a . b(t) = rhs, one per window and selected component."""

    a: FloatArray  # (m, 3)
    y: FloatArray  # (m,) window mean of the measured component
    mu: FloatArray  # (m,) window mean of the IGRF component
    t: FloatArray  # (m,)
    window: NDArray[np.intp]  # (m,)
    mode: NDArray[np.str_]  # (m,)
    comp: NDArray[np.intp]  # (m,)
    #: (m,) window mean of the field-proportional error D_hat . B_ref (see
    #: :func:`_field_proportional`); zeros until estimated
    e: FloatArray | None = None

    def subset(self, keep: BoolArray) -> _Rows:
        return _Rows(
            self.a[keep],
            self.y[keep],
            self.mu[keep],
            self.t[keep],
            self.window[keep],
            self.mode[keep],
            self.comp[keep],
            None if self.e is None else self.e[keep],
        )

    def __len__(self) -> int:
        return int(self.y.shape[0])

    def types(self) -> list[tuple[str, int]]:
        return sorted({(str(m), int(c)) for m, c in zip(self.mode, self.comp, strict=True)})

    def of_type(self, mode: str, comp: int) -> BoolArray:
        return np.asarray((self.mode == mode) & (self.comp == comp), dtype=bool)


# --------------------------------------------------------------------------------------------
# windows


def _segments(ctx: Context, candidate: BoolArray, max_gap_s: float) -> list[NDArray[np.intp]]:
    """Index arrays of contiguous single-mode stretches of candidate samples."""
    mode = ctx.tm.mode
    change = np.zeros(ctx.n, dtype=np.int64)
    change[1:] = mode[1:] != mode[:-1]
    mode_run = np.cumsum(change)
    idx = np.flatnonzero(candidate)
    if idx.size == 0:
        return []
    t = ctx.t[idx]
    brk = np.zeros(idx.size, dtype=bool)
    brk[1:] = (mode_run[idx[1:]] != mode_run[idx[:-1]]) | (np.diff(t) > max_gap_s)
    seg_id = np.cumsum(brk)
    bounds = np.flatnonzero(np.diff(seg_id)) + 1
    return [s for s in np.split(idx, bounds) if s.size >= 3]


def _grid(t: FloatArray, step_s: float) -> NDArray[np.intp]:
    """Indices of a subset of samples at most about ``step_s`` apart (ends included)."""
    cell = np.floor((t - t[0]) / step_s).astype(np.int64)
    pick = np.empty(t.size, dtype=bool)
    pick[0] = True
    pick[1:] = cell[1:] != cell[:-1]
    pick[-1] = True
    return np.flatnonzero(pick)


def _window_integrals(
    t: FloatArray,
    channels: Callable[[NDArray[np.intp]], FloatArray],
    nch: int,
    tau: FloatArray,
    chunk: int = 1 << 16,
) -> FloatArray:
    """Exact integrals over [tau_k, tau_k+1] of the piecewise-linear interpolant of samples.

    ``channels(i)`` returns the (len(i), nch) values at sample indices i; it is called chunk
    by chunk (bounded memory for any number of samples) and once for the window-end rows.
    Window k holds the samples a_k..b_k with tau_k <= t < tau_k+1; its integral is the
    trapezoid sum over [t_a, t_b] plus the partial intervals [tau_k, t_a] and [t_b, tau_k+1]
    integrated exactly (linear interpolation between the neighbouring samples).
    """
    n = t.size
    k_win = tau.size - 1
    dt = np.diff(t)
    half = np.zeros(n + 1)
    half[1:n] = 0.5 * dt
    a = np.searchsorted(t, tau[:-1], side="left")
    b = np.searchsorted(t, tau[1:], side="left") - 1
    out = np.zeros((k_win, nch))
    wid = np.searchsorted(tau, t, side="right") - 1  # window of each sample (-1, k_win: none)
    for c0 in range(0, n, chunk):
        c1 = min(n, c0 + chunk)
        w = wid[c0:c1]
        sel = np.flatnonzero((w >= 0) & (w < k_win))
        if sel.size == 0:
            continue
        local = sel + c0
        vals = channels(local) * (half[local] + half[local + 1])[:, None]
        ws = w[sel]
        first = np.flatnonzero(np.concatenate(([True], ws[1:] != ws[:-1])))
        out[ws[first]] += np.add.reduceat(vals, first, axis=0)
    jj = np.maximum(a - 1, 0)
    bb = np.minimum(b + 1, n - 1)
    ends = channels(np.concatenate([a, b, jj, bb]))
    fa, fb, fj, fbb = np.split(ends, 4)
    # remove the halves of the intervals that lie outside [t_a, t_b]
    out -= fa * half[a][:, None]
    out -= fb * half[b + 1][:, None]
    # left partial interval [tau_k, t_a] inside (t_{a-1}, t_a)
    d = np.where(a >= 1, dt[np.minimum(jj, n - 2)], 0.0)
    u = np.where(d > 0, (tau[:-1] - t[jj]) / np.where(d > 0, d, 1.0), 1.0)
    out += (d * 0.5 * (1 - u) ** 2)[:, None] * fj + (d * 0.5 * (1 - u**2))[:, None] * fa
    # right partial interval [t_b, tau_k+1] inside (t_b, t_{b+1})
    d = np.where(b + 1 <= n - 1, dt[np.minimum(b, n - 2)], 0.0)
    u = np.where(d > 0, (tau[1:] - t[b]) / np.where(d > 0, d, 1.0), 0.0)
    out += (d * (u - 0.5 * u**2))[:, None] * fb + (d * 0.5 * u**2)[:, None] * fbb
    return np.asarray(out, dtype=np.float64)


#: spacing (s) of the geometry grid: orbit phase, frames at grid points and IGRF-14
_GEOMETRY_STEP_S = 10.0


class _MeasuredChannels:
    """Per-sample channels of a stretch: speed-weighted T @ B (3), weight (1), weight * time
    (1) and, with quaternions, T (9); T = I for the nominal attitude."""

    def __init__(
        self, ctx: Context, seg: NDArray[np.intp], t: FloatArray, earth: bool, scale: float
    ) -> None:
        self.ctx, self.seg, self.t, self.earth, self.scale = ctx, seg, t, earth, scale
        self.quats = ctx.tm.quat_wxyz
        self.nch = 5 if self.quats is None else 14

    def __call__(self, i: NDArray[np.intp]) -> FloatArray:
        ctx, idx = self.ctx, self.seg[i]
        v = ctx.v_km_s[idx]
        speed = np.linalg.norm(v, axis=1) / self.scale if self.earth else np.ones(idx.size)
        b_body = ctx.b_body_nT[idx]
        out = np.empty((idx.size, self.nch))
        if self.quats is None:
            out[:, 0:3] = b_body * speed[:, None]
        else:
            R = quat_to_rows_body_to_eci(self.quats[idx])  # body -> ECI
            r = ctx.r_km[idx]
            if self.earth:
                frame = lvlh_rows(r, v)
            else:
                frame = sun_pointing_rows(r, v, sun_unit_teme(self.t[i]))
            T = np.matmul(frame, R)  # body -> transformation frame
            out[:, 0:3] = np.einsum("nij,nj->ni", T, b_body) * speed[:, None]
            out[:, 5:14] = T.reshape(-1, 9) * speed[:, None]
        out[:, 3] = speed
        out[:, 4] = speed * (self.t[i] - self.t[0])
        return out


def find_windows(ctx: Context, modes: tuple[str, ...] = MODES) -> list[Window]:
    """Whole-orbit windows inside contiguous single-mode stretches (see module docstring).

    The measured field is integrated at full rate. The geometry that varies on the orbit time
    scale — the orbit phase that places the window ends, and the transformation-frame
    components of IGRF-14 (mu) — is evaluated on a <= 10 s grid of the same samples: the
    phase is then interpolated to the window ends (error < 1 ms) and mu integrated on the grid
    (trapezoid error < 0.02 nT for a window), which keeps a day of 10 Hz data cheap.
    """
    og = ctx.config.orbit_geometry
    mode_all = ctx.tm.mode
    in_modes = np.zeros(ctx.n, dtype=bool)
    for m in modes:
        in_modes |= mode_all == m
    candidate = ctx.usable & ctx.attitude_known & in_modes
    windows: list[Window] = []
    quats = ctx.tm.quat_wxyz
    for seg in _segments(ctx, candidate, og.max_gap_s):
        t = ctx.t[seg]
        g = _grid(t, _GEOMETRY_STEP_S)
        sg = seg[g]
        tg = t[g]
        rg, vg = ctx.r_km[sg], ctx.v_km_s[sg]
        phase_g = orbit_phase_rad(rg, vg, tg)
        n_orbits = int(np.floor(float(phase_g[-1] - phase_g[0]) / TWO_PI + 1e-9))
        if n_orbits < 1:
            continue
        mode = str(mode_all[seg[0]])
        earth = mode == "earth"
        tau = np.interp(phase_g[0] + TWO_PI * np.arange(n_orbits + 1), phase_g, tg)
        tau[0] = t[0]
        # mu: frame components of IGRF on the grid
        frame_g = lvlh_rows(rg, vg) if earth else sun_pointing_rows(rg, vg, sun_unit_teme(tg))
        speed_g = np.linalg.norm(vg, axis=1) if earth else np.ones(tg.size)
        scale = float(np.mean(speed_g))
        speed_g = speed_g / scale
        grid_vals = np.column_stack(
            [matvec(frame_g, igrf_teme(rg, tg)) * speed_g[:, None], speed_g]
        )
        Jg = _window_integrals(tg, grid_vals.__getitem__, 4, tau)
        channels = _MeasuredChannels(ctx, seg, t, earth, scale)
        J = _window_integrals(t, channels, channels.nch, tau)
        starts = np.searchsorted(t, tau[:-1], side="left")
        stops = np.searchsorted(t, tau[1:], side="left")
        for k in range(n_orbits):
            norm = J[k, 3]
            A = np.eye(3) if quats is None else J[k, 5:14].reshape(3, 3) / norm
            windows.append(
                Window(
                    mode=mode,
                    start_unix=float(tau[k]),
                    end_unix=float(tau[k + 1]),
                    mid_unix=float(t[0] + J[k, 4] / norm),
                    samples=int(stops[k] - starts[k]),
                    A=A,
                    y=J[k, 0:3] / norm,
                    mu=Jg[k, 0:3] / Jg[k, 3],
                    sample_index=seg[starts[k] : stops[k]],
                )
            )
    return windows


def _rows_from(windows: list[Window], gains: dict[str, tuple[bool, bool, bool]]) -> _Rows:
    a, y, mu, t, wi, mo, co = [], [], [], [], [], [], []
    for i, w in enumerate(windows):
        g = gains.get(w.mode, (False, False, False))
        for k in range(3):
            if g[k]:
                a.append(w.A[k])
                y.append(w.y[k])
                mu.append(w.mu[k])
                t.append(w.mid_unix)
                wi.append(i)
                mo.append(w.mode)
                co.append(k)
    return _Rows(
        a=np.asarray(a, dtype=np.float64).reshape(-1, 3),
        y=np.asarray(y, dtype=np.float64),
        mu=np.asarray(mu, dtype=np.float64),
        t=np.asarray(t, dtype=np.float64),
        window=np.asarray(wi, dtype=np.intp),
        mode=np.asarray(mo, dtype=np.str_),
        comp=np.asarray(co, dtype=np.intp),
    )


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

    def design(self, rows: _Rows) -> FloatArray:
        """(m, 3 (d+1)) design matrix; unknowns ordered axis-major: c[axis, j]."""
        ph = self.phi(rows.t)
        return np.asarray(
            (rows.a[:, :, None] * ph[:, None, :]).reshape(len(rows), -1), dtype=np.float64
        )

    def per_second(self, c: FloatArray) -> FloatArray:
        """(3, d+1) normalised coefficients -> nT / s**j."""
        return np.asarray(c / self.span_s ** np.arange(self.degree + 1)[None, :], dtype=np.float64)


@dataclass
class _Solve:
    sol: LsqSolution
    rows: _Rows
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
    rows: _Rows,
    basis: _TimeBasis,
    ctx: Context,
    windows: list[Window],
    reference_igrf: bool,
) -> _Solve:
    """Weighted LS with iteratively estimated per-row-type scatter."""
    p = 3 * (basis.degree + 1)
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
            dof = n_k - (basis.degree + 1)
            if dof >= 1:
                s = float(np.sqrt(np.sum(resid[sel] ** 2) / dof)) * _student_factor(dof)
                s = max(s, _noise_floor(ctx, windows, rows, sel))
            else:
                s = _fallback_scatter(ctx, windows, rows, sel, sol.x, basis, reference_igrf)
            scatter[(mode, comp)] = s
            weights[sel] = 1.0 / s**2
        sol = solve_with_prior(G, rhs, weights, prior)
    c = sol.x.reshape(3, basis.degree + 1)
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


def _noise_floor(ctx: Context, windows: list[Window], rows: _Rows, sel: BoolArray) -> float:
    """White-noise floor of a window mean: a scatter below it is chance, not information."""
    n = np.array([windows[int(i)].samples for i in rows.window[sel]], dtype=np.float64)
    noise = float(np.nanmax(ctx.noise_nT)) if np.any(np.isfinite(ctx.noise_nT)) else 0.0
    return noise / float(np.sqrt(max(float(np.mean(n)), 1.0)))


def _fallback_scatter(
    ctx: Context,
    windows: list[Window],
    rows: _Rows,
    sel: BoolArray,
    x: FloatArray,
    basis: _TimeBasis,
    reference_igrf: bool,
) -> float:
    """Per-window error when too few windows to measure it: the sample-level RMS of the row's
    residual, i.e. errors assumed fully correlated within a window (conservative)."""
    c = x.reshape(3, basis.degree + 1)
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


#: at most this many samples enter the field-proportional fit (evenly spread over the windows;
#: 8,000 size the shift to ~1 nT in tests/test_orbit_geometry.py)
_FP_SAMPLES = 8_000


def _field_proportional(
    ctx: Context, windows: list[Window], rows: _Rows, degree: int
) -> tuple[FloatArray, dict[str, Any]]:
    """Errors that neither average out over an orbit nor scatter between windows shift the
    bias systematically, unseen by the window scatter: errors proportional to the field (scale
    factors, non-orthogonality, misalignment of the mounting or the attitude) and the nearly
    uniform ring-current field. Fit them in the magnetometer frame on a subset of the window
    samples, r(t) = B_m(t) - B_ref(t) = D_hat . B_ref(t) + q_hat . d(t) + c_mode(t) + noise
    (a full 3x3 D_hat; q_hat nT along the dipole axis d, as ``twostep`` co-estimates it; a
    polynomial per mode and axis absorbing the bias), and return each row's window mean of
    e = D_hat . B_ref + q_hat . d: the same linear solve applied to it gives the bias shift
    such errors cause, which is added to sigma. IGRF-14 is used here only to size an error,
    never in the estimate of ``reference_mean: zero``."""
    none: dict[str, Any] = {"checked": False}
    used = sorted({int(i) for i in rows.window})
    if not used:
        return np.zeros(len(rows)), none
    per_window = max(_FP_SAMPLES // len(used), 32)
    parts, owner = [], []
    for wi in used:
        idx = windows[wi].sample_index
        if idx.size > per_window:
            idx = idx[:: int(np.ceil(idx.size / per_window))]
        parts.append(idx)
        owner.append(np.full(idx.size, wi, dtype=np.intp))
    idx = np.concatenate(parts)
    win = np.concatenate(owner)
    b_ref = ctx.b_ref_mag_at(idx)
    att = ctx.attitude_rows_at(idx)
    t = ctx.t[idx]
    epoch = 0.5 * (float(t.min()) + float(t.max()))
    axis = matvec(att, ring_current_axis_teme(t, epoch)) @ ctx.mount  # magnetometer frame
    r = ctx.tm.b_nT[idx] - b_ref
    ok = np.isfinite(b_ref).all(axis=1) & np.isfinite(r).all(axis=1) & np.isfinite(axis).all(1)
    idx, win = idx[ok], win[ok]
    b_ref, r, att, t, axis = b_ref[ok], r[ok], att[ok], t[ok], axis[ok]
    n = idx.size
    modes = np.array([windows[int(w)].mode for w in win])
    tau = (t - float(t.min())) / max(float(np.ptp(t)), 1.0) if n else t
    poly = tau[:, None] ** np.arange(max(degree, 1) + 1)[None, :]  # (n, d + 1)
    labels = sorted(set(modes.tolist()))
    nc = poly.shape[1] * len(labels)
    p = 9 + 1 + 3 * nc  # D (row-major), q, then per axis the mode polynomials
    if n < 4 * p:
        return np.zeros(len(rows)), none
    per_axis = np.hstack([(modes == m)[:, None] * poly for m in labels])  # (n, nc)
    G = np.zeros((n, 3, p))
    for j in range(3):
        G[:, j, 3 * j : 3 * j + 3] = b_ref / 1e4
        G[:, j, 10 + j * nc : 10 + (j + 1) * nc] = per_axis
    G[:, :, 9] = axis
    G2 = G.reshape(3 * n, p)
    y = r.reshape(-1)
    keep = np.ones(n, dtype=bool)
    coef = np.zeros(p)
    for _ in range(2):  # least squares, then once more without > 5 sigma outliers
        rows3 = np.repeat(keep, 3)
        coef = np.asarray(np.linalg.lstsq(G2[rows3], y[rows3], rcond=None)[0], dtype=np.float64)
        res = (y - G2 @ coef).reshape(n, 3)
        mad = np.median(np.abs(res[keep]), axis=0) * 1.4826
        inliers = np.all(np.abs(res) <= 5.0 * np.maximum(mad, 0.1), axis=1)
        if np.count_nonzero(inliers) < 4 * p:
            break
        keep = inliers
    D = coef[:9].reshape(3, 3) / 1e4  # r_j = sum_i D[j, i] B_ref_i + q d_j + ...
    q = float(coef[9])
    e_mag = b_ref @ D.T + q * axis
    e_body = e_mag @ ctx.mount.T  # v_body = M v_mag
    # each row's window mean of component k of T . e_body
    frame = ctx.nominal_rows_at(idx)  # windows are single-mode: the sample's mode is theirs
    T = np.matmul(frame, np.transpose(att, (0, 2, 1)))  # body -> transformation frame
    te = np.einsum("nij,nj->ni", T, e_body)
    sums = np.zeros((len(windows), 3))
    np.add.at(sums, win, te)
    counts = np.bincount(win, minlength=len(windows)).astype(np.float64)
    means = sums / np.maximum(counts, 1.0)[:, None]
    e_rows = means[rows.window, rows.comp]
    return np.asarray(e_rows, dtype=np.float64), {
        "checked": True,
        "samples": int(n),
        "D": [[float(x) for x in row] for row in D],
        "ring_current_nT": q,
        "rms_nT": float(np.sqrt(np.mean(e_mag**2))),
    }


def _geometric_row_residual(rows: _Rows, basis: _TimeBasis) -> dict[tuple[str, int], float]:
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
    rows: _Rows, windows: list[Window], ctx: Context, basis: _TimeBasis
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
    return summary, {
        "rows": diag_rows,
        "model_order": order,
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


def estimate_orbit_geometry(ctx: Context) -> EstimateResult:
    """Run ``orbit_geometry`` on prepared telemetry (see the module docstring)."""
    cfg = ctx.config
    og = cfg.orbit_geometry
    igrf = og.reference_mean == "igrf"
    gains = og.gain_table
    windows = find_windows(ctx)
    rows = _rows_from(windows, gains)
    rows.e, fp_diag = _field_proportional(ctx, windows, rows, og.poly_degree)

    used_windows = [w for i, w in enumerate(windows) if np.any(rows.window == i)]
    if used_windows:
        valid_from = min(w.start_unix for w in used_windows)
        valid_to = max(w.end_unix for w in used_windows)
    else:
        valid_from, valid_to = float(ctx.t[0]), float(ctx.t[-1])
    period = _median_window_length(windows)
    basis = _TimeBasis(
        t0_unix=valid_to, span_s=max(valid_to - valid_from, period, 1.0), degree=og.poly_degree
    )

    summary, diag_main = _estimate_rows(rows, windows, ctx, basis)

    per_mode: dict[str, ModeBias] | None = None
    if cfg.per_mode:
        per_mode = {}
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
                poly=BiasPolynomial(og.poly_degree, s_mode.coeffs, basis.t0_unix),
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

    used_mask = np.zeros(ctx.n, dtype=bool)
    for w in used_windows:
        used_mask[w.sample_index] = True
    used_idx = np.flatnonzero(used_mask)
    poly = BiasPolynomial(og.poly_degree, summary.coeffs, basis.t0_unix)
    result = EstimateResult(
        method="orbit_geometry",
        bias_nT=summary.bias,
        sigma_nT=summary.sigma,
        valid_axes=summary.valid,
        valid_from_unix=valid_from,
        valid_to_unix=valid_to,
        samples_used=int(used_idx.size),
        samples_rejected=int(np.count_nonzero(~ctx.usable)),
        samples_total=ctx.n,
        windows=len(used_windows),
        config=cfg.to_dict(),
        geometric_residual_nT=None if igrf else summary.geo,
        per_mode=per_mode,
        poly=poly,
    )
    result.residual_rms_nT = _residual_rms(ctx, result, used_idx)
    result.diagnostics = {
        **diag_main,
        "window_list": [
            {
                "mode": w.mode,
                "start": unix_to_iso(w.start_unix),
                "end": unix_to_iso(w.end_unix),
                "samples": w.samples,
            }
            for w in used_windows
        ],
        "field_proportional": fp_diag,
        "orbit_period_s": period,
        "attitude": "quaternions" if ctx.tm.has_quaternions else "nominal",
        "ephemeris": "telemetry" if ctx.tm.has_ephemeris else "tle",
        "reference_mean": og.reference_mean,
    }
    if not used_windows:
        result.diagnostics["reason"] = (
            "no whole orbit inside a contiguous single-mode stretch with selected gains"
        )
    return result


def _poly_coeffs(mb: ModeBias) -> FloatArray:
    assert mb.poly is not None
    return mb.poly.coefficients_nT


def _median_window_length(windows: list[Window]) -> float:
    if not windows:
        return 0.0
    return float(np.median([w.end_unix - w.start_unix for w in windows]))


#: at most this many samples enter the residual RMS (an evenly spread subset of those used)
_RMS_SAMPLES = 20_000


def _residual_rms(ctx: Context, result: EstimateResult, idx: NDArray[np.intp]) -> float | None:
    """RMS (nT, per component) of the corrected samples against IGRF-14, samples used only."""
    if idx.size == 0:
        return None
    if idx.size > _RMS_SAMPLES:
        idx = idx[:: int(np.ceil(idx.size / _RMS_SAMPLES))]
    corr = result.correction_nT(ctx.t[idx], ctx.tm.mode[idx])
    resid = ctx.tm.b_nT[idx] - corr - ctx.b_ref_mag_at(idx)
    good = np.isfinite(resid).all(axis=1)
    if not np.any(good):
        return None
    return float(np.sqrt(np.mean(resid[good] ** 2)))
