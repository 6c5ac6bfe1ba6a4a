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
from .constants import TWO_PI
from .context import Context
from .ephemeris import orbit_phase_rad
from .frames import lvlh_rows, matvec, quat_to_rows_body_to_eci, sun_pointing_rows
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
    candidate = ctx.usable_without_torquer & ctx.attitude_known & in_modes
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
