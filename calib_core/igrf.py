"""IGRF-14 main-field synthesis, vectorised and regular at the poles.

Model: the International Geomagnetic Reference Field, 14th generation (IAGA V-MOD, 2024;
Alken et al. 2021, Earth Planets Space 73:49 for the series; coefficients
doi:10.5281/zenodo.14012302) from the ``IGRF14.shc`` file of the ppigrf package
(:mod:`calib_core._igrf_basis`).

Conventions: positions in km, geocentric; ECEF is the frame of the coefficients, TEME is
rotated from it by the GMST angle of :func:`calib_core.frames.gmst_rad` (polar motion
ignored); spherical components B_r (up), B_θ (south), B_φ (east); fields in nT. Each point has
its own time (Unix s), as a calendar-exact decimal year; the coefficients are linear in it
between the 5-year epochs, 2025-2030 is the secular-variation extrapolation, and dates outside
1900.0-2030.0 raise ``ValueError``. How the field is synthesised without angles:
docs/methods_derivations.md, "IGRF-14 synthesis".
"""

from __future__ import annotations

import functools
import itertools
import math
import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._arrays import FloatArray
from ._igrf_basis import BASIS, GAUSS, MONO_OFF, NB, field_map, q_coefficients, read_shc, shc_path
from .constants import IGRF_REFERENCE_RADIUS_KM
from .frames import gmst_rad
from .timeutil import decimal_year

IntArray = NDArray[np.intp]

__all__ = ["dipole_axis_ecef", "igrf_ecef", "igrf_spherical", "igrf_teme", "set_igrf_threads"]

_CHUNK = 4096  # most points per chunk: amortises numpy call overhead; ~16 MB of work arrays
# columns per BLAS call: small enough for OpenBLAS's single-threaded path (4x faster here)
_GEMM_COLS = 128


@dataclass(frozen=True)
class _Model:
    epochs_yr: FloatArray  # (T,) decimal years
    epochs_unix: FloatArray  # (T,) Unix seconds of the same instants
    gauss_nT: FloatArray  # (T, 195) in GAUSS order
    weights: FloatArray  # (T − 1, 6, 221): rows 0-2 W at epoch k (nT), rows 3-5 dW/dt (nT/yr)
    q_coef: tuple[FloatArray, ...]  # q_coefficients()
    year_start_unix: FloatArray  # (Y + 1,) Unix seconds of 1 January of years year0.. year0 + Y
    year0: int


def _year_start_unix(year: int) -> float:
    return float(np.datetime64(f"{year:04d}-01-01", "s").astype(np.int64))


def _decimal_year_to_unix(year: float) -> float:
    """Unix seconds of a calendar-exact decimal year (inverse of timeutil.decimal_year)."""
    whole = math.floor(year)
    start, end = _year_start_unix(whole), _year_start_unix(whole + 1)
    return start + (year - whole) * (end - start)


@functools.cache
def _model() -> _Model:
    """Parsed coefficients and synthesis weights, computed once per process."""
    epochs, gauss = read_shc(shc_path())
    fmap = field_map()
    w_epoch = np.einsum("cbg,tg->tcb", fmap, gauss)  # (T, 3, 221)
    slope = np.diff(w_epoch, axis=0) / np.diff(epochs)[:, None, None]
    year0 = math.floor(epochs[0])
    years = range(year0, math.floor(epochs[-1]) + 2)
    return _Model(
        epochs_yr=epochs,
        epochs_unix=np.array([_decimal_year_to_unix(float(y)) for y in epochs]),
        gauss_nT=gauss,
        weights=np.ascontiguousarray(np.concatenate([w_epoch[:-1], slope], axis=1)),
        q_coef=tuple(np.ascontiguousarray(c) for c in q_coefficients()),
        year_start_unix=np.array([_year_start_unix(y) for y in years]),
        year0=year0,
    )


def _years_since_epoch(model: _Model, t_unix: FloatArray, k: IntArray) -> FloatArray:
    """Calendar-exact decimal year (as timeutil.decimal_year) minus the epoch of interval k."""
    starts = model.year_start_unix
    i = np.searchsorted(starts, t_unix, side="right") - 1
    frac = (t_unix - starts[i]) / (starts[i + 1] - starts[i])
    out: FloatArray = (i + model.year0 - model.epochs_yr[k]) + frac
    return out


# --------------------------------------------------------------------------- evaluation


def _basis_blocks() -> list[tuple[int, int, int]]:
    """Per m: (first row in Y, first n − m, number of degrees) of the cos rows; sin rows follow."""
    return [
        (BASIS.index((max(m, 2), m, 0)), max(m, 2) - m, NB + 1 - max(m, 2)) for m in range(NB + 1)
    ]


_BASIS_BLOCKS = _basis_blocks()


class _Workspace:
    """Scratch arrays of one thread, and the views the kernel works on (no slicing per call)."""

    def __init__(self, q_coef: tuple[FloatArray, ...]) -> None:
        self.q_coef = q_coef
        self.mono = np.empty((MONO_OFF[-1], _CHUNK))
        self.q = np.zeros((NB + 1, NB + 1, _CHUNK))  # [n − m, m]
        self.w = np.empty((NB + 1, _CHUNK), dtype=np.complex128)  # (v_x + i v_y)^m
        self.w_re = np.empty((NB + 1, _CHUNK))
        self.w_im = np.empty((NB + 1, _CHUNK))
        self.basis = np.empty((len(BASIS), _CHUNK))
        self.out = np.empty((6, _CHUNK))
        self.views: dict[int, _Views] = {}


class _Views:
    """Views of a workspace for chunks of n points."""

    def __init__(self, ws: _Workspace, n: int) -> None:
        off = MONO_OFF
        mono, q, w = ws.mono[:, :n], ws.q[:, :, :n], ws.w[:, :n]
        self.mono, self.w, self.w_re, self.w_im = mono, w, ws.w_re[:, :n], ws.w_im[:, :n]
        self.basis, self.out = ws.basis[:, :n], ws.out[:, :n]
        self.mono_steps = [
            (
                mono[off[d - 1]],
                mono[off[d]],
                mono[off[d - 2] : off[d - 1]],
                mono[off[d] + 1 : off[d + 1]],
            )
            for d in range(2, NB + 1)
        ]
        self.q_steps = [
            (ws.q_coef[d], mono[off[d] : off[d + 1]], q[d, : NB + 1 - d]) for d in range(NB + 1)
        ]
        self.w_steps = [(w[m - 1], w[m]) for m in range(2, NB + 1)]
        row, d0, cnt = _BASIS_BLOCKS[0]
        self.m0 = (self.basis[row : row + cnt], q[d0 : d0 + cnt, 0])
        self.products = []
        for m in range(1, NB + 1):
            row, d0, cnt = _BASIS_BLOCKS[m]
            src = q[d0 : d0 + cnt, m]
            self.products.append(
                (
                    src,
                    self.w_re[m],
                    self.basis[row : row + cnt],
                    self.w_im[m],
                    self.basis[row + cnt : row + 2 * cnt],
                )
            )
        self.gemm_blocks = [
            (self.basis[:, j : j + _GEMM_COLS], self.out[:, j : j + _GEMM_COLS])
            for j in range(0, n, _GEMM_COLS)
        ]


_local = threading.local()


def _views(n: int) -> _Views:
    """This thread's views for a chunk of n points."""
    ws: _Workspace | None = getattr(_local, "ws", None)
    if ws is None:
        ws = _local.ws = _Workspace(_model().q_coef)
    views = ws.views.get(n)
    if views is None:
        if len(ws.views) > 4:
            ws.views.clear()
        views = ws.views[n] = _Views(ws, n)
    return views


def _harmonics(
    vw: _Views, vx: FloatArray, vy: FloatArray, vz: FloatArray, rho2: FloatArray
) -> FloatArray:
    """The 221 solid harmonics Y at v (|v|² = rho2), as rows of vw.basis."""
    mul = np.multiply
    vw.mono[0] = 1.0
    vw.mono[1] = vz
    for prev, cur, prev2, cur_rest in vw.mono_steps:  # v_z^d, then v_z^(d-2l) ρ^(2l) for l >= 1
        mul(prev, vz, out=cur)
        mul(prev2, rho2, out=cur_rest)
    for coef, mono_d, q_d in vw.q_steps:  # Q_n^m for all m at n − m = d
        np.matmul(coef, mono_d, out=q_d)
    w1 = vw.w[1]
    w1.real = vx
    w1.imag = vy
    for prev, cur in vw.w_steps:
        mul(prev, w1, out=cur)
    np.copyto(vw.w_re[1:], vw.w[1:].real)
    np.copyto(vw.w_im[1:], vw.w[1:].imag)
    np.copyto(*vw.m0)
    for q_m, re, cos_rows, im, sin_rows in vw.products:
        mul(q_m, re, out=cos_rows)
        mul(q_m, im, out=sin_rows)
    return vw.basis


@dataclass(frozen=True)
class _Times:
    """Model interval k of each point (one int for one time) and the times, sorted by k."""

    interval: IntArray | int
    t_unix: FloatArray | float
    order: IntArray | None  # permutation that sorted the points by interval, if one was needed
    tau_yr: float = 0.0  # years since epoch k, for one time


def _times(t_unix: ArrayLike, n_points: int) -> _Times:
    model = _model()
    t = np.asarray(t_unix, dtype=np.float64)
    if t.size not in (1, n_points):
        raise ValueError(f"t_unix must be one time or one per point ({n_points}), got {t.size}")
    if t.size == 0:
        return _Times(interval=np.zeros(0, dtype=np.intp), t_unix=np.zeros(0), order=None)
    if not np.all(np.isfinite(t)):
        raise ValueError("t_unix must be finite Unix seconds (UTC)")
    lo, hi = model.epochs_unix[0], model.epochs_unix[-1]
    t_min, t_max = float(np.min(t)), float(np.max(t))
    if t_min < lo or t_max > hi:
        span = np.array([t_min, t_max])
        if np.all(np.abs(span) < 9e9):  # decimal_year works in datetime64[ns]: about ±285 years
            y = decimal_year(span)
        else:
            y = 1970.0 + span / (365.2425 * 86400.0)
        raise ValueError(
            f"IGRF-14 is defined from {model.epochs_yr[0]:.1f} to {model.epochs_yr[-1]:.1f} "
            f"(decimal years, inclusive); the times given span {y[0]:.4f} to {y[1]:.4f}"
        )
    last = model.epochs_unix.size - 2
    kk = np.minimum(np.searchsorted(model.epochs_unix, t.reshape(-1), side="right") - 1, last)
    if t.size == 1:
        k = int(kk[0])
        tau = float(_years_since_epoch(model, t.reshape(-1), kk)[0])
        return _Times(interval=k, t_unix=float(t.reshape(-1)[0]), order=None, tau_yr=tau)
    t = t.reshape(-1)
    order = None
    if np.any(kk[1:] < kk[:-1]):
        order = np.argsort(kk.astype(np.int16), kind="stable")  # radix sort
        kk, t = kk[order], t[order]
    return _Times(interval=kk, t_unix=t, order=order)


def _cartesian_chunk(
    times: _Times,
    i0: int,
    i1: int,
    vx: FloatArray,
    vy: FloatArray,
    vz: FloatArray,
    rho2: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """B_x, B_y, B_z (nT) of points i0:i1 at v = (a/r) r̂, in the frame of v."""
    model = _model()
    vw = _views(i1 - i0)
    basis = _harmonics(vw, vx, vy, vz, rho2)
    tau: FloatArray | float
    if isinstance(times.interval, int):
        weights = model.weights[times.interval]
        tau = times.tau_yr
    else:
        kk = times.interval[i0:i1]
        weights = model.weights[kk[0]]
        tau = _years_since_epoch(model, np.asarray(times.t_unix)[i0:i1], kk)
    if isinstance(times.interval, int) or kk[0] == kk[-1]:
        for block, out_block in vw.gemm_blocks:
            np.matmul(weights, block, out=out_block)
    else:  # sorted by interval: each interval is a contiguous run of columns
        edges = [0, *(np.flatnonzero(np.diff(kk)) + 1).tolist(), i1 - i0]
        for j0, j1 in itertools.pairwise(edges):
            for c0 in range(j0, j1, _GEMM_COLS):
                c1 = min(c0 + _GEMM_COLS, j1)
                np.matmul(model.weights[kk[j0]], basis[:, c0:c1], out=vw.out[:, c0:c1])
    out, rho = vw.out, np.sqrt(rho2)
    return (
        (out[0] + tau * out[3]) * rho,
        (out[1] + tau * out[4]) * rho,
        (out[2] + tau * out[5]) * rho,
    )


_executor_lock = threading.Lock()
#: threads of a large synthesis; None: one per core (:func:`set_igrf_threads`)
_threads: list[int | None] = [None]


def set_igrf_threads(n: int | None) -> None:
    """The threads a synthesis of more than one chunk of points, and ``estimate_all`` running
    its methods side by side, may use: ``n`` (1: only the calling thread), or None for one per
    core (the default). A process that runs one job per core (a job worker) sets 1, as it
    limits its BLAS threads."""
    if n is not None and n < 1:
        raise ValueError(f"igrf threads must be >= 1 or None, got {n}")
    _threads[0] = n


def _cores() -> int:
    return _threads[0] or os.cpu_count() or 1


def thread_budget() -> int:
    """The threads calib_core's parallel work may use: the IGRF synthesis and the methods of
    :func:`calib_core.estimate.estimate_all` (:func:`set_igrf_threads`; default one per core)."""
    return _cores()


@functools.cache
def _executor(n_threads: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=n_threads, thread_name_prefix="igrf")


def _for_chunks(n_points: int, task: Callable[[int, int], None]) -> None:
    """Run task(i0, i1) over equal chunks of at most _CHUNK points, on all allowed cores
    (:func:`set_igrf_threads`) if > 1 chunk."""
    cores = _cores()
    n_chunks = -(-n_points // _CHUNK)
    if n_chunks > 1 and cores > 1:
        n_chunks = -(-n_chunks // cores) * cores  # a multiple of the cores, for balance
    size = -(-n_points // max(n_chunks, 1))
    bounds = [(i, min(i + size, n_points)) for i in range(0, n_points, max(size, 1))]
    if len(bounds) > 1 and cores > 1:
        with _executor_lock:
            pool = _executor(cores)
        list(pool.map(lambda b: task(*b), bounds))
    else:
        for i0, i1 in bounds:
            task(i0, i1)


def _positions(r_km: ArrayLike, name: str) -> tuple[FloatArray, tuple[int, ...]]:
    r = np.asarray(r_km, dtype=np.float64)
    if r.shape[-1:] != (3,) or r.ndim > 2:
        raise ValueError(f"{name} must have shape (N, 3) or (3,), got {r.shape}")
    return r.reshape(-1, 3), r.shape


def _inverse_r2(rr2: FloatArray) -> FloatArray:
    if not (np.all(np.isfinite(rr2)) and np.all(rr2 > 0.0)):
        raise ValueError("positions must be finite and away from the Earth's centre")
    out: FloatArray = IGRF_REFERENCE_RADIUS_KM / rr2
    return out


def _points(order: IntArray | None, i0: int, i1: int) -> slice | IntArray:
    """Caller's indices of the points i0:i1 in interval order (gathered and scattered per chunk)."""
    return slice(i0, i1) if order is None else order[i0:i1]


def igrf_ecef(r_ecef_km: ArrayLike, t_unix: ArrayLike) -> FloatArray:
    """IGRF-14 field (nT), ECEF components, at ECEF positions (N, 3) or (3,), km.

    ``t_unix``: one time or one per point (Unix seconds, UTC, 1900.0-2030.0). The result has
    the shape of ``r_ecef_km``.
    """
    r, shape = _positions(r_ecef_km, "r_ecef_km")
    times = _times(t_unix, r.shape[0])
    out = np.empty_like(r)

    def task(i0: int, i1: int) -> None:
        p = _points(times.order, i0, i1)
        x, y, z = r[p, 0], r[p, 1], r[p, 2]
        s = _inverse_r2(x * x + y * y + z * z)  # a / |r|²: v = s r, ρ² = a s
        b = _cartesian_chunk(times, i0, i1, x * s, y * s, z * s, IGRF_REFERENCE_RADIUS_KM * s)
        for c in range(3):
            out[p, c] = b[c]

    _for_chunks(r.shape[0], task)
    return out.reshape(shape)


def igrf_teme(r_teme_km: ArrayLike, t_unix: ArrayLike) -> FloatArray:
    """IGRF-14 field (nT), TEME components, at TEME positions (N, 3) or (3,), km.

    Positions are rotated to ECEF and the field back by the GMST angle θ of
    :func:`calib_core.frames.gmst_rad` (IAU-82): r_ecef = R3(θ) r_teme, the rotation of
    ``frames.teme_to_ecef_rows``. ``t_unix`` as in :func:`igrf_ecef`.
    """
    r, shape = _positions(r_teme_km, "r_teme_km")
    times = _times(t_unix, r.shape[0])
    out = np.empty_like(r)

    def task(i0: int, i1: int) -> None:
        p = _points(times.order, i0, i1)
        x, y, z = r[p, 0], r[p, 1], r[p, 2]
        t = times.t_unix if isinstance(times.t_unix, float) else times.t_unix[i0:i1]
        theta = gmst_rad(t)
        c, sn = np.cos(theta), np.sin(theta)
        s = _inverse_r2(x * x + y * y + z * z)
        xe, ye = (c * x + sn * y) * s, (c * y - sn * x) * s
        bx, by, bz = _cartesian_chunk(times, i0, i1, xe, ye, z * s, IGRF_REFERENCE_RADIUS_KM * s)
        out[p, 0] = c * bx - sn * by
        out[p, 1] = sn * bx + c * by
        out[p, 2] = bz

    _for_chunks(r.shape[0], task)
    return out.reshape(shape)


def igrf_spherical(
    r_km: ArrayLike, colat_rad: ArrayLike, lon_rad: ArrayLike, t_unix: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """IGRF-14 geocentric components (B_r up, B_θ south, B_φ east), nT.

    Inputs broadcast together: geocentric radius (km), colatitude and east longitude (rad), Unix
    time (UTC, 1900.0-2030.0; one, or one per point). Finite and exact at the poles (θ = 0, π),
    where B_θ and B_φ refer to the south and east of the meridian ``lon_rad``. The outputs have
    the broadcast shape.
    """
    r_a, th_a, ph_a, t_a = (
        np.asarray(v, dtype=np.float64) for v in (r_km, colat_rad, lon_rad, t_unix)
    )
    shape = np.broadcast_shapes(r_a.shape, th_a.shape, ph_a.shape, t_a.shape)
    r_f, th_f, ph_f = (np.broadcast_to(v, shape).reshape(-1) for v in (r_a, th_a, ph_a))
    n = r_f.size
    if n and not (np.all(np.isfinite(r_f)) and np.min(r_f) > 0.0):
        raise ValueError("r_km must be finite and positive")
    times = _times(t_a if t_a.size == 1 else np.broadcast_to(t_a, shape), n)
    b_r, b_t, b_p = np.empty(n), np.empty(n), np.empty(n)

    def task(i0: int, i1: int) -> None:
        p = _points(times.order, i0, i1)
        th, ph = th_f[p], ph_f[p]
        st, ct, sp, cp = np.sin(th), np.cos(th), np.sin(ph), np.cos(ph)
        rho = IGRF_REFERENCE_RADIUS_KM / r_f[p]
        rs = rho * st
        bx, by, bz = _cartesian_chunk(times, i0, i1, rs * cp, rs * sp, rho * ct, rho * rho)
        horiz = bx * cp + by * sp
        b_r[p] = horiz * st + bz * ct
        b_t[p] = horiz * ct - bz * st
        b_p[p] = by * cp - bx * sp

    _for_chunks(n, task)
    return b_r.reshape(shape), b_t.reshape(shape), b_p.reshape(shape)


def dipole_axis_ecef(t_unix: ArrayLike) -> FloatArray:
    """Unit vector (ECEF) of the geomagnetic dipole axis, pointing to the north geomagnetic pole.

    From the IGRF-14 degree-1 Gauss coefficients at ``t_unix`` (one time -> (3,), N times ->
    (N, 3); interpolated as the field is): ``-(g11, h11, g10) / |(g11, h11, g10)|``, the
    direction opposite the Earth's dipole moment; the IGRF releases tabulate these poles (e.g.
    Alken et al. 2021, Table 4). In 2025 it is at about 80.8 N, 72.8 W (geocentric).
    """
    model = _model()
    t = np.asarray(t_unix, dtype=np.float64)
    _times(t, t.size)  # validates the date range
    flat = t.reshape(-1)
    last = model.epochs_unix.size - 2
    k = np.minimum(np.searchsorted(model.epochs_unix, flat, side="right") - 1, last)
    tau = _years_since_epoch(model, flat, k)
    cols = [GAUSS.index(key) for key in ((1, 1, 0), (1, 1, 1), (1, 0, 0))]  # g11, h11, g10
    g0 = model.gauss_nT[k][:, cols]
    rate = (model.gauss_nT[k + 1][:, cols] - g0) / np.diff(model.epochs_yr)[k][:, None]
    axis = -(g0 + tau[:, None] * rate)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return np.asarray(axis.reshape((*t.shape, 3)), dtype=np.float64)
