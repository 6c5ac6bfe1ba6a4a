"""Whole-orbit windows of the ``orbit_geometry`` estimator and their row equations.

A window is one orbit (the in-plane orbit phase advances by exactly 2 pi) inside a contiguous
single-mode stretch; its averages A = <T>, y = <T B> and mu = <T B_ref> (T body -> the mode's
transformation frame; EP averages weighted by speed) give the rows a . b(t) = y - mu of the
solve in :mod:`calib_core.orbit_geometry`. Times Unix s, fields nT, positions km (TEME).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ._arrays import BoolArray, FloatArray
from ._orbit_harmonics import MIN_COVERAGE, HarmonicFit, fit_design, line_weight, node_angles
from .constants import TWO_PI
from .context import Context
from .ephemeris import orbit_phase_rad
from .frames import (
    lvlh_components,
    lvlh_rows,
    matvec,
    quat_components_body_to_eci,
    quat_to_rows_body_to_eci,
    sun_pointing_rows,
)
from .igrf import igrf_teme
from .sun import sun_unit_teme

MODES = ("earth", "sun")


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
    #: fraction of the orbit the samples cover (1 for a whole orbit without gaps)
    coverage: float = 1.0
    #: the mode's harmonic fit that the averages subtract (None: plain whole-orbit means),
    #: and the positions of the window's grid points in it
    harmonic: HarmonicFit | None = None
    grid_position: NDArray[np.intp] | None = None


@dataclass
class Rows:
    """Row equations a . b(t) = rhs, one per window and selected component."""

    a: FloatArray  # (m, 3)
    y: FloatArray  # (m,) window mean of the measured component
    mu: FloatArray  # (m,) window mean of the IGRF component
    t: FloatArray  # (m,)
    window: NDArray[np.intp]  # (m,)
    mode: NDArray[np.str_]  # (m,)
    comp: NDArray[np.intp]  # (m,)
    #: (m,) window mean of the field-proportional error D_hat . B_ref (see
    #: :func:`calib_core.orbit_geometry._field_proportional`); zeros until estimated
    e: FloatArray | None = None
    #: (m, n_reg) normalised regressor values of the rows (``calib_core._orbit_regressors``)
    h: FloatArray | None = None

    def subset(self, keep: BoolArray) -> Rows:
        return Rows(
            self.a[keep],
            self.y[keep],
            self.mu[keep],
            self.t[keep],
            self.window[keep],
            self.mode[keep],
            self.comp[keep],
            None if self.e is None else self.e[keep],
            None if self.h is None else self.h[keep],
        )

    @property
    def n_reg(self) -> int:
        return 0 if self.h is None else int(self.h.shape[1])

    @property
    def n_reg_fitted(self) -> int:
        """Regressor columns that are not zero (fitted)."""
        return 0 if self.h is None else int(np.count_nonzero(np.any(self.h != 0.0, axis=0)))

    def __len__(self) -> int:
        return int(self.y.shape[0])

    def types(self) -> list[tuple[str, int]]:
        return sorted({(str(m), int(c)) for m, c in zip(self.mode, self.comp, strict=True)})

    def of_type(self, mode: str, comp: int) -> BoolArray:
        return np.asarray((self.mode == mode) & (self.comp == comp), dtype=bool)


# --------------------------------------------------------------------------------------------
# windows


def _segments(
    ctx: Context, candidate: BoolArray, max_gap_s: float
) -> list[tuple[NDArray[np.intp], FloatArray]]:
    """Index arrays of contiguous single-mode stretches of candidate samples, with their
    times."""
    mode_run = ctx.mode_run
    idx = np.flatnonzero(candidate)
    if idx.size == 0:
        return []
    t = ctx.t[idx]
    run = mode_run[idx]
    brk = (run[1:] != run[:-1]) | (np.diff(t) > max_gap_s)  # a new stretch at sample k + 1
    bounds = np.flatnonzero(brk) + 1
    pieces = zip(np.split(idx, bounds), np.split(t, bounds), strict=True)
    return [(s, ts) for s, ts in pieces if s.size >= 3]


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
    chunk: int = 1 << 14,
) -> FloatArray:
    """Exact integrals over [tau_k, tau_k+1] of the piecewise-linear interpolant of samples.

    ``channels(i)`` returns the (nch, len(i)) values at sample indices i (channel-major: each
    channel a contiguous row); it is called chunk by chunk (bounded memory for any number of
    samples) and once for the window-end rows. Window k holds the samples a_k..b_k with
    tau_k <= t < tau_k+1; its integral is the trapezoid sum over [t_a, t_b] plus the partial
    intervals [tau_k, t_a] and [t_b, tau_k+1] integrated exactly (linear interpolation between
    the neighbouring samples).
    """
    n = t.size
    k_win = tau.size - 1
    dt = np.diff(t)
    half = np.zeros(n + 1)
    half[1:n] = 0.5 * dt
    a = np.searchsorted(t, tau[:-1], side="left")
    b = np.searchsorted(t, tau[1:], side="left") - 1
    out = np.zeros((k_win, nch))
    # samples a_k..b_k of window k are consecutive: each chunk is cut at the window bounds
    lo = np.clip(a, 0, n)
    hi = np.clip(b + 1, lo, n)
    for k in range(k_win):
        for c0 in range(int(lo[k]), int(hi[k]), chunk):
            c1 = min(int(hi[k]), c0 + chunk)
            vals = channels(np.arange(c0, c1))
            # einsum: no BLAS, so the sums do not depend on its threads
            out[k] += np.einsum("cm,m->c", vals, half[c0:c1] + half[c0 + 1 : c1 + 1])
    jj = np.maximum(a - 1, 0)
    bb = np.minimum(b + 1, n - 1)
    ends = channels(np.concatenate([a, b, jj, bb])).T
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


def _rows_of(a: FloatArray, idx: NDArray[np.intp]) -> FloatArray:
    """(k, len(idx)) contiguous copy of the columns of a (n, k) at rows idx."""
    return np.ascontiguousarray(np.take(a, idx, axis=0).T)  # take: faster than a[idx]


class _MeasuredChannels:
    """Per-sample channels of a stretch, channel-major (nch, n): speed-weighted T @ B (3),
    weight (1), weight * time (1) and, with quaternions, T (9) row-major; T = I for the
    nominal attitude. Computed component by component (contiguous rows, no per-sample 3x3
    stacks)."""

    def __init__(
        self, ctx: Context, seg: NDArray[np.intp], t: FloatArray, earth: bool, scale: float
    ) -> None:
        self.ctx, self.seg, self.t, self.earth, self.scale = ctx, seg, t, earth, scale
        self.quats = ctx.tm.quat_wxyz
        self.nch = 5 if self.quats is None else 14

    def __call__(self, i: NDArray[np.intp]) -> FloatArray:
        ctx, idx = self.ctx, self.seg[i]
        v = _rows_of(ctx.v_km_s, idx)  # (3, n)
        if self.earth:
            speed = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) / self.scale
        else:
            speed = np.ones(idx.size)
        b = _rows_of(ctx.b_body_nT, idx)
        out = np.empty((self.nch, idx.size))
        if self.quats is None:
            np.multiply(b, speed, out=out[0:3])
        else:
            R = quat_components_body_to_eci(_rows_of(self.quats, idx))
            r = _rows_of(ctx.r_km, idx)
            if self.earth:
                F = lvlh_components(r, v)
            else:
                F = np.moveaxis(sun_pointing_rows(r.T, v.T, sun_unit_teme(self.t[i])), 0, -1)
            T = out[5:14].reshape(3, 3, -1)
            tmp = np.empty(idx.size)
            for j in range(3):
                for k in range(3):
                    np.multiply(F[j, 0], R[0, k], out=T[j, k])
                    for m in (1, 2):
                        np.multiply(F[j, m], R[m, k], out=tmp)
                        T[j, k] += tmp
            for j in range(3):
                np.multiply(T[j, 0], b[0], out=out[j])
                for m in (1, 2):
                    np.multiply(T[j, m], b[m], out=tmp)
                    out[j] += tmp
            out[0:3] *= speed
            out[5:14] *= speed
        out[3] = speed
        np.multiply(speed, self.t[i] - self.t[0], out=out[4])
        return out


@dataclass
class _Stretch:
    """A contiguous single-mode stretch and its geometry on the <= 10 s grid."""

    seg: NDArray[np.intp]  # sample indices
    t: FloatArray  # (n,) times of seg
    grid: NDArray[np.intp]  # positions in seg of the grid points
    mode: str
    run: int  # the mode run (between mode changes) the stretch belongs to
    phase: FloatArray  # (g,) in-plane angle since the stretch start
    speed: FloatArray  # (g,) EP: |v| / mean; SP: ones
    scale: float  # the mean speed
    mu: FloatArray  # (g, 3) frame components of IGRF-14
    b_ref_eci_nT: FloatArray  # (g, 3) IGRF-14, ECI
    #: (g, 3) harmonic parts of the measured field and of mu (zeros without harmonics)
    p_meas: FloatArray | None = None
    p_ref: FloatArray | None = None

    @property
    def tg(self) -> FloatArray:
        return np.asarray(self.t[self.grid], dtype=np.float64)


def _stretch(ctx: Context, seg: NDArray[np.intp], t: FloatArray, run: int) -> _Stretch:
    g = _grid(t, _GEOMETRY_STEP_S)
    sg, tg = seg[g], t[g]
    rg, vg = ctx.r_km[sg], ctx.v_km_s[sg]
    mode = str(ctx.tm.mode[seg[0]])
    earth = mode == "earth"
    frame_g = lvlh_rows(rg, vg) if earth else sun_pointing_rows(rg, vg, sun_unit_teme(tg))
    speed_g = np.linalg.norm(vg, axis=1) if earth else np.ones(tg.size)
    scale = float(np.mean(speed_g))
    b_ref = igrf_teme(rg, tg)
    return _Stretch(
        seg=seg,
        t=t,
        grid=g,
        mode=mode,
        run=run,
        phase=orbit_phase_rad(rg, vg, tg),
        speed=speed_g / scale,
        scale=scale,
        mu=matvec(frame_g, b_ref),
        b_ref_eci_nT=b_ref,
    )


def _measured_frame(ctx: Context, idx: NDArray[np.intp], T: FloatArray | None) -> FloatArray:
    """(n, 3) T @ B_body at samples, T (n, 3, 3) from :func:`_frame_T` (None: T = I, the
    nominal attitude)."""
    b = ctx.b_body_nT[idx]
    if T is None:
        return np.asarray(b, dtype=np.float64)
    return np.asarray(np.einsum("nij,nj->ni", T, b), dtype=np.float64)


def _frame_T(ctx: Context, idx: NDArray[np.intp], mode: str) -> FloatArray:
    r, v = ctx.r_km[idx], ctx.v_km_s[idx]
    frame = (
        lvlh_rows(r, v) if mode == "earth" else sun_pointing_rows(r, v, sun_unit_teme(ctx.t[idx]))
    )
    assert ctx.tm.quat_wxyz is not None
    return np.asarray(np.matmul(frame, quat_to_rows_body_to_eci(ctx.tm.quat_wxyz[idx])))


def _harmonics(ctx: Context, stretches: list[_Stretch]) -> HarmonicFit | None:
    """Fit one mode's harmonic design on its stretches' grids; store the harmonic parts of
    the measured field and of mu on each stretch. None where it does not apply."""
    if not stretches:
        return None
    mode = stretches[0].mode
    idx = np.concatenate([s.seg[s.grid] for s in stretches])
    r, v, t = ctx.r_km[idx], ctx.v_km_s[idx], ctx.t[idx]
    T = None if ctx.tm.quat_wxyz is None else _frame_T(ctx, idx, mode)
    fit = fit_design(idx, t, node_angles(r, v, t), line_weight(r, v, mode == "earth"), T)
    if fit is None:
        return None
    p_meas, p_ref = fit.parts(
        [_measured_frame(ctx, idx, T), np.concatenate([s.mu for s in stretches])]
    )
    fit.frame_T = T
    if len(stretches) == 1:  # IGRF-14 of one call for exactly these points
        fit.b_ref_eci_nT = stretches[0].b_ref_eci_nT
    bounds = np.cumsum([0] + [s.grid.size for s in stretches])
    for s, a, b in zip(stretches, bounds[:-1], bounds[1:], strict=True):
        s.p_meas, s.p_ref = p_meas[a:b], p_ref[a:b]
    return fit


def find_windows(ctx: Context, modes: tuple[str, ...] = MODES) -> list[Window]:
    """Orbit windows of single-mode stretches (see module docstring).

    The measured field is integrated at full rate. The geometry that varies on the orbit time
    scale — the orbit phase that places the window ends, the transformation-frame components
    of IGRF-14 (mu) and the harmonic parts (:mod:`calib_core._orbit_harmonics`) — is
    evaluated on a <= 10 s grid of the same samples: the phase is then interpolated to the
    window ends (error < 1 ms) and mu integrated on the grid (trapezoid error < 0.02 nT for a
    window), which keeps a day of 10 Hz data cheap. A mode whose harmonics leave the bias
    determined gets an orbit window per orbit of each mode run, gaps inside it allowed (at
    least :data:`MIN_COVERAGE` of the orbit covered); otherwise whole orbits inside
    contiguous stretches only.
    """
    og = ctx.config.orbit_geometry
    mode_run = ctx.mode_run
    # the mode of each run, then of each sample: no string comparison per sample
    run_starts = np.flatnonzero(np.r_[True, mode_run[1:] != mode_run[:-1]])
    run_in_modes = np.isin(ctx.tm.mode[run_starts], modes)
    candidate = ctx.usable_without_torquer & ctx.attitude_known & run_in_modes[mode_run]
    stretches = [
        _stretch(ctx, seg, t, int(mode_run[seg[0]]))
        for seg, t in _segments(ctx, candidate, og.max_gap_s)
    ]
    windows: list[Window] = []
    for m in modes:
        mine = [s for s in stretches if s.mode == m]
        fit = _harmonics(ctx, mine)
        if fit is not None:
            for run in sorted({s.run for s in mine}):
                windows += _run_windows(ctx, [s for s in mine if s.run == run], fit)
        else:
            for s in mine:
                windows += _whole_orbits(ctx, s)
    return sorted(windows, key=lambda w: w.start_unix)


def _whole_orbits(ctx: Context, s: _Stretch) -> list[Window]:
    """Whole orbits inside one contiguous stretch (no harmonics)."""
    n_orbits = int(np.floor(float(s.phase[-1] - s.phase[0]) / TWO_PI + 1e-9))
    if n_orbits < 1:
        return []
    tg, t = s.tg, s.t
    tau = np.interp(s.phase[0] + TWO_PI * np.arange(n_orbits + 1), s.phase, tg)
    tau[0] = t[0]
    pieces = _Pieces(ctx, s, tau)
    return [_window([pieces.acc(np.array([k]))], s.mode, 1.0) for k in range(n_orbits)]


def _run_windows(ctx: Context, run: list[_Stretch], fit: HarmonicFit) -> list[Window]:
    """The whole orbits (in orbit phase) of a mode run, gaps between its stretches allowed:
    each window sums the pieces of the stretches inside it and is kept when they cover at
    least MIN_COVERAGE of the orbit; a run shorter than one orbit gives no window."""
    tg = np.concatenate([s.tg for s in run])
    sg = np.concatenate([s.seg[s.grid] for s in run])
    phase = orbit_phase_rad(ctx.r_km[sg], ctx.v_km_s[sg], tg)
    n_orbits = int(np.floor(float(phase[-1]) / TWO_PI + 1e-9))
    if n_orbits < 1:
        return []
    tau = np.interp(TWO_PI * np.arange(n_orbits + 1), phase, tg)
    pieces = []
    for s in run:
        lo, hi = max(float(s.t[0]), float(tau[0])), min(float(s.t[-1]), float(tau[-1]))
        if hi <= lo:
            continue
        inside = tau[(tau > lo) & (tau < hi)]
        bounds = np.concatenate([[lo], inside, [hi]])
        orbit = np.clip(np.searchsorted(tau, bounds[:-1], side="right") - 1, 0, n_orbits - 1)
        cover = np.diff(np.interp(bounds, tg, phase)) / TWO_PI
        pieces.append((_Pieces(ctx, s, bounds), orbit, cover))
    out: list[Window] = []
    for k in range(n_orbits):
        accs = [p.acc(np.flatnonzero(o == k)) for p, o, _ in pieces if np.any(o == k)]
        coverage = sum(float(np.sum(c[o == k])) for _, o, c in pieces)
        if accs and coverage >= MIN_COVERAGE:
            w = _window(accs, run[0].mode, min(coverage, 1.0))
            w.harmonic = fit
            w.grid_position = np.flatnonzero(np.isin(fit.index, w.sample_index))
            out.append(w)
    return out


@dataclass
class _Acc:
    """Sums over some intervals of one stretch."""

    J: FloatArray  # full-rate channels (see _MeasuredChannels)
    Jg: FloatArray  # grid channels: mu speed (3), speed, p_meas speed (3), p_ref speed (3)
    t_weighted: float  # integral of speed * t
    samples: int
    index: NDArray[np.intp]
    start: float
    end: float


class _Pieces:
    """Integrals of a stretch over the intervals between sorted ``bounds`` (times)."""

    def __init__(self, ctx: Context, s: _Stretch, bounds: FloatArray) -> None:
        channels = _MeasuredChannels(ctx, s.seg, s.t, s.mode == "earth", s.scale)
        self.J = _window_integrals(s.t, channels, channels.nch, bounds)
        zeros = np.zeros_like(s.mu)
        pm = zeros if s.p_meas is None else s.p_meas
        pr = zeros if s.p_ref is None else s.p_ref
        sp = s.speed[:, None]
        grid_vals = np.column_stack([s.mu * sp, s.speed, pm * sp, pr * sp])
        grid_rows = np.ascontiguousarray(grid_vals.T)
        self.Jg = _window_integrals(s.tg, lambda i: grid_rows[:, i], 10, bounds)
        self.starts = np.searchsorted(s.t, bounds[:-1], side="left")
        self.stops = np.searchsorted(s.t, bounds[1:], side="left")
        self.stops[-1] = max(self.stops[-1], s.t.size if bounds[-1] >= s.t[-1] else 0)
        self.bounds, self.s = bounds, s

    def acc(self, sel: NDArray[np.intp]) -> _Acc:
        J = self.J[sel].sum(axis=0)
        idx = np.concatenate(
            [self.s.seg[a:b] for a, b in zip(self.starts[sel], self.stops[sel], strict=True)]
        )
        return _Acc(
            J=J,
            Jg=self.Jg[sel].sum(axis=0),
            t_weighted=float(J[4] + self.s.t[0] * J[3]),
            samples=int(idx.size),
            index=idx,
            start=float(self.bounds[sel[0]]),
            end=float(self.bounds[sel[-1] + 1]),
        )


def _window(accs: list[_Acc], mode: str, coverage: float) -> Window:
    J = np.sum([a.J for a in accs], axis=0)
    Jg = np.sum([a.Jg for a in accs], axis=0)
    norm, norm_g = J[3], Jg[3]
    A = np.eye(3) if J.size == 5 else J[5:14].reshape(3, 3) / norm
    return Window(
        mode=mode,
        start_unix=min(a.start for a in accs),
        end_unix=max(a.end for a in accs),
        mid_unix=sum(a.t_weighted for a in accs) / norm,
        samples=sum(a.samples for a in accs),
        A=A,
        y=J[0:3] / norm - Jg[4:7] / norm_g,
        mu=(Jg[0:3] - Jg[7:10]) / norm_g,
        sample_index=np.concatenate([a.index for a in accs]),
        coverage=coverage,
    )


def rows_from(windows: list[Window], gains: dict[str, tuple[bool, bool, bool]]) -> Rows:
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
    return Rows(
        a=np.asarray(a, dtype=np.float64).reshape(-1, 3),
        y=np.asarray(y, dtype=np.float64),
        mu=np.asarray(mu, dtype=np.float64),
        t=np.asarray(t, dtype=np.float64),
        window=np.asarray(wi, dtype=np.intp),
        mode=np.asarray(mo, dtype=np.str_),
        comp=np.asarray(co, dtype=np.intp),
    )
