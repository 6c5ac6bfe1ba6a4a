"""IGRF-14 along the ephemeris as splines, and the reference field at block means.

The field is evaluated on a <= 10 s grid of the samples and interpolated by a cubic spline per
contiguous stretch (:class:`IgrfSplines`; the context's docstring says why 10 s suffice).

The companion estimators (``twostep``, ``attitude_ls``) fit block means (:mod:`calib_core._blocks`)
and need only the block means of the reference: of B_IGRF (ECI), of |B_IGRF|^2 and, with
attitude, of A B_IGRF (A the ECI-to-body rotation). :func:`block_reference` computes them at the
block rate instead of at every sample:

- B_IGRF from the spline at the block's mean time t_k, with the second-order term of its sample
  times' spread: mean B = B(t_k) + 1/2 var_k B''(t_k), mean |B|^2 = |B(t_k)|^2 +
  var_k (|B'(t_k)|^2 + B(t_k) . B''(t_k)) (exact for a cubic over the block);
- the mean rotation exactly: A is quadratic in the (normalised) quaternion, so the block mean of
  A is A's formula applied to the block means of the ten quaternion products;
- mean(A B) = mean(A) mean(B) + var_k A'(t_k) B'(t_k), their covariance over the block (the
  body turning while the field changes, ~0.1 nT for 5 s blocks in Earth-pointing), with A' from
  neighbouring blocks (:func:`calib_core._blocks.block_rate`); what the remaining terms do to the
  estimates is bounded by tests/core/test_block_reference.py.

Blocks outside a splined stretch (sparse data, short stretches) are averaged sample by sample
with IGRF-14 evaluated at each sample, as before. Times Unix s, fields nT (TEME components).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline

from ._arrays import BoolArray, FloatArray
from ._blocks import Blocks, block_rate
from .frames import matvec, quat_to_rows_body_to_eci
from .igrf import igrf_teme

#: spacing of the IGRF evaluation grid (s)
IGRF_GRID_STEP_S = 10.0


@dataclass(frozen=True)
class IgrfSplines:
    """Stretches [first_unix, last_unix] of the samples and the spline of each (None: the
    field is evaluated directly at its samples: too few samples or sparse data)."""

    first_unix: FloatArray  # (S,)
    last_unix: FloatArray  # (S,)
    splines: tuple[CubicSpline | None, ...]

    def _stretch_of(
        self, t_first: FloatArray, t_last: FloatArray
    ) -> tuple[NDArray[np.intp], BoolArray]:
        """The stretch of each span [t_first, t_last] (by its start) and whether the span lies
        inside it."""
        s = np.searchsorted(self.first_unix, t_first, side="right") - 1
        inside = (s >= 0) & (t_last <= self.last_unix[np.maximum(s, 0)])
        return s, np.asarray(inside, dtype=bool)

    def at(self, t: FloatArray, r_km: FloatArray) -> FloatArray:
        """The field (n, 3) at any samples (t, r): from the spline of the stretch holding t
        (interpolation, never extrapolation), else synthesised at (t, r); NaN where r is not
        finite. At the samples the splines were built from, each stretch's spline or, for a
        stretch without one, the synthesis."""
        out = np.full((t.size, 3), np.nan)
        placed = np.isfinite(r_km).all(axis=1)
        s, inside = self._stretch_of(t, t)
        inside &= placed
        direct = placed & ~inside
        for j, spline in enumerate(self.splines):
            k = np.flatnonzero(inside & (s == j))
            if spline is None:
                direct[k] = True
            elif k.size:
                out[k] = spline(t[k])
        if direct.any():
            out[direct] = igrf_teme(r_km[direct], t[direct])
        return out

    def at_blocks(
        self, t_first: FloatArray, t_last: FloatArray, t_mean: FloatArray, var_s2: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
        """Block means of B (K, 3) and |B|^2 (K,) and dB/dt (K, 3) at the mean times, from
        the splines (module docstring), and which blocks lie inside one splined stretch (the
        others are NaN)."""
        K = t_mean.size
        b = np.full((K, 3), np.nan)
        rate = np.full((K, 3), np.nan)
        h2 = np.full(K, np.nan)
        s, inside = self._stretch_of(t_first, t_last)
        for j, spline in enumerate(self.splines):
            if spline is None:
                continue
            k = np.flatnonzero(inside & (s == j))
            if k.size == 0:
                continue
            f, d1, d2 = spline(t_mean[k]), spline(t_mean[k], 1), spline(t_mean[k], 2)
            v = var_s2[k]
            b[k] = f + 0.5 * v[:, None] * d2
            rate[k] = d1
            h2[k] = np.einsum("ki,ki->k", f, f) + v * (
                np.einsum("ki,ki->k", d1, d1) + np.einsum("ki,ki->k", f, d2)
            )
        ok = np.isfinite(h2)
        return b, h2, rate, np.asarray(ok, dtype=bool)


def igrf_splines(t: FloatArray, r_km: FloatArray) -> IgrfSplines:
    """IGRF-14 at (t, r) (sorted times) on a <= 10 s grid with a cubic spline per stretch;
    stretches split where the sampling has a gap of more than the grid step."""
    n = t.size

    def whole() -> IgrfSplines:
        one = np.array([t[0] if n else np.nan])
        last = np.array([t[-1] if n else np.nan])
        return IgrfSplines(one, last, (None,))

    if n < 64:
        return whole()
    dt = np.diff(t)
    if float(np.median(dt)) >= IGRF_GRID_STEP_S / 2:
        return whole()
    breaks = np.flatnonzero(dt > IGRF_GRID_STEP_S) + 1
    starts = np.concatenate([[0], breaks])
    ends = np.concatenate([breaks, [n]])
    # grid samples: first sample of each grid cell in each stretch, plus stretch ends
    cell = np.floor((t - t[0]) / IGRF_GRID_STEP_S).astype(np.int64)
    pick = np.zeros(n, dtype=bool)
    pick[0] = True
    pick[1:] = cell[1:] != cell[:-1]
    pick[starts] = True
    pick[ends - 1] = True
    gidx = np.flatnonzero(pick)
    b_grid = igrf_teme(r_km[gidx], t[gidx])
    splines: list[CubicSpline | None] = []
    for a, b in zip(starts, ends, strict=True):
        sel = gidx[(gidx >= a) & (gidx < b)]
        if sel.size < 4:
            splines.append(None)
            continue
        splines.append(CubicSpline(t[sel], b_grid[np.searchsorted(gidx, sel)], axis=0))
    return IgrfSplines(
        first_unix=t[starts],
        last_unix=t[ends - 1],
        splines=tuple(splines),
    )


@dataclass(frozen=True)
class BlockReference:
    """Block means of the reference field (module docstring); (K, ...) per block."""

    b_eci_nT: FloatArray  # (K, 3) IGRF-14, ECI
    h2_nT2: FloatArray  # (K,) |IGRF-14|^2
    rows: FloatArray | None  # (K, 3, 3) ECI -> body rotation (with attitude)
    b_body_nT: FloatArray | None  # (K, 3) A IGRF-14, body frame (with attitude)
    spline_blocks: int  # blocks computed from the splines (the others sample by sample)

    def take(self, keep: BoolArray) -> BlockReference:
        return dataclasses.replace(
            self,
            b_eci_nT=self.b_eci_nT[keep],
            h2_nT2=self.h2_nT2[keep],
            rows=None if self.rows is None else self.rows[keep],
            b_body_nT=None if self.b_body_nT is None else self.b_body_nT[keep],
        )

    @property
    def ok(self) -> BoolArray:
        good = np.isfinite(self.h2_nT2) & np.isfinite(self.b_eci_nT).all(axis=1)
        if self.b_body_nT is not None:
            good &= np.isfinite(self.b_body_nT).all(axis=1)
        return np.asarray(good, dtype=bool)


def mean_rows_eci_to_body(q_wxyz: FloatArray, blocks: Blocks) -> FloatArray:
    """(K, 3, 3) exact block means of the ECI -> body rotation of the quaternions (N, 4) (the
    transpose of :func:`calib_core.frames.quat_to_rows_body_to_eci`): block means of the
    quaternion products, then the rotation's formula, which is linear in them."""
    w, x, y, z = (q_wxyz[:, i][blocks.index] for i in range(4))
    inv = 1.0 / (w * w + x * x + y * y + z * z)  # normalisation, as for each sample's rotation
    prods = np.empty((9, w.size))
    for row, (a, b) in enumerate(
        ((x, x), (y, y), (z, z), (x, y), (x, z), (y, z), (w, x), (w, y), (w, z))
    ):
        np.multiply(a, b, out=prods[row])
        prods[row] *= inv
    m = np.add.reduceat(prods, blocks.starts, axis=1) / blocks.count[None, :]
    xx, yy, zz, xy, xz, yz, wx, wy, wz = m
    out = np.empty((m.shape[1], 3, 3))
    # rows of body -> ECI transposed: out[k, i, j] = R_b2e[k, j, i]
    out[:, 0, 0] = 1.0 - 2.0 * (yy + zz)
    out[:, 1, 0] = 2.0 * (xy - wz)
    out[:, 2, 0] = 2.0 * (xz + wy)
    out[:, 0, 1] = 2.0 * (xy + wz)
    out[:, 1, 1] = 1.0 - 2.0 * (xx + zz)
    out[:, 2, 1] = 2.0 * (yz - wx)
    out[:, 0, 2] = 2.0 * (xz - wy)
    out[:, 1, 2] = 2.0 * (yz + wx)
    out[:, 2, 2] = 1.0 - 2.0 * (xx + yy)
    return out


def block_time_variance(t_unix: FloatArray, blocks: Blocks) -> FloatArray:
    """(K,) variance of each block's sample times about its mean time (s^2)."""
    if len(blocks) == 0:
        return np.zeros(0)
    d = t_unix[blocks.index] - np.repeat(blocks.t_unix, blocks.count)
    return np.asarray(np.add.reduceat(d * d, blocks.starts) / blocks.count, dtype=np.float64)


def block_reference(
    blocks: Blocks,
    t_unix: FloatArray,
    r_km: FloatArray,
    splines: IgrfSplines,
    q_wxyz: FloatArray | None,
) -> BlockReference:
    """Block means of the reference field (module docstring); with ``q_wxyz`` also of the
    rotation and of the field in the body frame."""
    K = len(blocks)
    last = blocks.index[blocks.starts + blocks.count - 1] if K else blocks.index
    t_first, t_last = t_unix[blocks.index[blocks.starts]], t_unix[last]
    var = block_time_variance(t_unix, blocks)
    b, h2, b_rate, fast = splines.at_blocks(t_first, t_last, blocks.t_unix, var)
    rows = body = None
    if q_wxyz is not None:
        rows = mean_rows_eci_to_body(q_wxyz, blocks)
        # mean(A B) = mean(A) mean(B) + var dA/dt dB/dt (to second order in the block's times)
        rows_rate = block_rate(rows.reshape(K, 9), blocks).reshape(K, 3, 3)
        body = matvec(rows, b) + var[:, None] * matvec(rows_rate, b_rate)
    slow = ~fast
    if np.any(slow):
        sub = blocks.take(slow, t_unix)
        idx = sub.index
        eci = igrf_teme(r_km[idx], t_unix[idx])
        k = np.flatnonzero(slow)

        def means(values: FloatArray) -> FloatArray:  # values (len(idx), ...) of sub's samples
            c = sub.count.reshape((-1,) + (1,) * (values.ndim - 1))
            return np.asarray(np.add.reduceat(values, sub.starts, axis=0) / c, dtype=np.float64)

        b[k] = means(eci)
        h2[k] = means(np.einsum("ni,ni->n", eci, eci))
        if body is not None and q_wxyz is not None:
            to_body = np.transpose(quat_to_rows_body_to_eci(q_wxyz[idx]), (0, 2, 1))
            body[k] = means(matvec(to_body, eci))
    return BlockReference(b, h2, rows, body, int(np.count_nonzero(fast)))
