"""The field-proportional error of ``orbit_geometry``: errors that neither average out over
an orbit nor scatter between windows (scale, non-orthogonality, misalignment, the nearly
uniform ring-current field), sized on the window samples and put through the same window
averages as the estimate (docs/methods.md, "orbit_geometry", step 5). Magnetometer frame, nT.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._arrays import FloatArray
from ._orbit_windows import Rows, Window
from ._ring_current import ring_current_axis_teme
from .context import Context
from .frames import matvec

#: at most this many samples enter the field-proportional fit (evenly spread over the windows;
#: 8,000 size the shift to ~1 nT in tests/core/test_orbit_geometry.py)
_FP_SAMPLES = 8_000


def _fp_samples(windows: list[Window], rows: Rows) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """At most ~``_FP_SAMPLES`` samples evenly spread over the windows the rows use, and the
    window of each."""
    used = sorted({int(i) for i in rows.window})
    per_window = max(_FP_SAMPLES // len(used), 32)
    parts, owner = [], []
    for wi in used:
        idx = windows[wi].sample_index
        if idx.size > per_window:
            idx = idx[:: int(np.ceil(idx.size / per_window))]
        parts.append(idx)
        owner.append(np.full(idx.size, wi, dtype=np.intp))
    return np.concatenate(parts), np.concatenate(owner)


def _fp_solve(G: FloatArray, r: FloatArray) -> FloatArray:
    """Least squares of r (n, 3) on G (n, 3, p), then once more without > 5 sigma outliers."""
    n, _, p = G.shape
    G2 = G.reshape(3 * n, p)
    y = r.reshape(-1)
    keep = np.ones(n, dtype=bool)
    coef = np.zeros(p)
    for _ in range(2):
        rows3 = np.repeat(keep, 3)
        coef = np.asarray(np.linalg.lstsq(G2[rows3], y[rows3], rcond=None)[0], dtype=np.float64)
        res = (y - G2 @ coef).reshape(n, 3)
        mad = np.median(np.abs(res[keep]), axis=0) * 1.4826
        inliers = np.all(np.abs(res) <= 5.0 * np.maximum(mad, 0.1), axis=1)
        if np.count_nonzero(inliers) < 4 * p:
            break
        keep = inliers
    return coef


def _fp_row_means(
    ctx: Context,
    idx: NDArray[np.intp],
    att: FloatArray,
    win: NDArray[np.intp],
    e_body: FloatArray,
    n_windows: int,
    rows: Rows,
) -> FloatArray:
    """Each row's window mean of component k of T . e_body (T body -> transformation frame)."""
    frame = ctx.nominal_rows_at(idx)  # windows are single-mode: the sample's mode is theirs
    T = np.matmul(frame, np.transpose(att, (0, 2, 1)))  # body -> transformation frame
    te = np.einsum("nij,nj->ni", T, e_body)
    # per component, the samples summed in order (as np.add.at, which is slower)
    sums = np.stack([np.bincount(win, weights=te[:, c], minlength=n_windows) for c in range(3)], 1)
    counts = np.bincount(win, minlength=n_windows).astype(np.float64)
    means = sums / np.maximum(counts, 1.0)[:, None]
    return np.asarray(means[rows.window, rows.comp], dtype=np.float64)


def _harmonic_part(
    ctx: Context, windows: list[Window], D: FloatArray, q: float, epoch: float
) -> FloatArray:
    """(windows, 3): each window's mean of the harmonic part of T . e that its averages
    subtract (zero for plain whole-orbit windows), on the grid of the mode's harmonic fit."""
    out = np.zeros((len(windows), 3))
    fits = {id(w.harmonic): w.harmonic for w in windows if w.harmonic is not None}
    for fit in fits.values():
        idx = fit.index
        att = ctx.attitude_rows_at(idx)
        axis = matvec(att, ring_current_axis_teme(ctx.t[idx], epoch)) @ ctx.mount
        e_body = (ctx.b_ref_mag_at(idx, fit.b_ref_eci_nT, att) @ D.T + q * axis) @ ctx.mount.T
        T = fit.frame_T
        if T is None:  # the nominal attitude: T = frame rows (attitude rows transposed)
            T = np.matmul(ctx.nominal_rows_at(idx), np.transpose(att, (0, 2, 1)))
        part = fit.parts([np.einsum("nij,nj->ni", T, e_body)])[0]
        for i, w in enumerate(windows):
            if w.harmonic is fit and w.grid_position is not None and w.grid_position.size:
                out[i] = part[w.grid_position].mean(axis=0)
    return np.nan_to_num(out)


def field_proportional(
    ctx: Context, windows: list[Window], rows: Rows, degree: int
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
    if not len(rows):
        return np.zeros(len(rows)), none
    idx, win = _fp_samples(windows, rows)
    att = ctx.attitude_rows_at(idx)
    b_ref = ctx.b_ref_mag_at(idx, rows=att)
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
    coef = _fp_solve(G, r)
    D = coef[:9].reshape(3, 3) / 1e4  # r_j = sum_i D[j, i] B_ref_i + q d_j + ...
    q = float(coef[9])
    e_mag = b_ref @ D.T + q * axis
    e_body = e_mag @ ctx.mount.T  # v_body = M v_mag
    e_rows = _fp_row_means(ctx, idx, att, win, e_body, len(windows), rows)
    e_rows -= _harmonic_part(ctx, windows, D, q, epoch)[rows.window, rows.comp]
    return np.asarray(e_rows, dtype=np.float64), {
        "checked": True,
        "samples": int(n),
        "D": [[float(x) for x in row] for row in D],
        "ring_current_nT": q,
        "rms_nT": float(np.sqrt(np.mean(e_mag**2))),
    }
