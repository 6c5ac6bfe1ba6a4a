"""Interpolation of tabulated states as a CCSDS OEM declares it, vectorised over query times.

- ``LAGRANGE`` of degree d: the polynomial through the d + 1 nodes nearest the query time
  (a window centred on it, shifted inwards at the ends), applied to positions and to
  velocities separately.
- ``HERMITE`` of degree d: the osculating polynomial through positions and velocities of
  n = max(2, ceil((d + 1) / 2)) nodes (degree 2n − 1 >= d); the velocity is its derivative.

Both use the Lagrange basis L_j(t) and its derivative over each window; the Hermite basis is
H_j = (1 − 2 (t − t_j) L_j'(t_j)) L_j², K_j = (t − t_j) L_j².
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ._arrays import FloatArray

IntArray = NDArray[np.intp]

INTERPOLATIONS = ("LAGRANGE", "HERMITE")


def window_points(method: str, degree: int) -> int:
    """Nodes per interpolation window for a method and degree."""
    if method == "HERMITE":
        return max(2, -(-(degree + 1) // 2))
    return degree + 1


def _windows(t_nodes: FloatArray, t: FloatArray, points: int) -> IntArray:
    """(M, points) node indices of the window nearest each query time."""
    n = t_nodes.size
    right = np.searchsorted(t_nodes, t, side="right")
    start = np.clip(right - (points + 1) // 2, 0, max(n - points, 0))
    idx: IntArray = start[:, None] + np.arange(points)[None, :]
    return idx


def _lagrange_basis(
    t_nodes: FloatArray, start: IntArray, tw: FloatArray, tq: FloatArray
) -> FloatArray:
    """Lagrange basis (M, p) in barycentric form: L_j = w_j ell(t) / (t − t_j), with the
    weights w_j = 1 / prod_{k != j} (t_j − t_k) computed once per distinct window."""
    p = tw.shape[1]
    starts, inverse = np.unique(start, return_inverse=True)
    uw = t_nodes[starts[:, None] + np.arange(p)[None, :]] - t_nodes[starts][:, None]
    den = uw[:, :, None] - uw[:, None, :]
    den[:, np.arange(p), np.arange(p)] = 1.0
    w = (1.0 / np.prod(den, axis=2))[inverse.ravel()]
    dt = tq[:, None] - tw
    hit = dt == 0.0
    dt_safe = np.where(hit, 1.0, dt)
    L: FloatArray = w * np.prod(dt, axis=1)[:, None] / dt_safe
    rows = hit.any(axis=1)
    L[rows] = hit[rows].astype(np.float64)
    return L


def _basis(tw: FloatArray, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Lagrange basis over windows tw (M, p) at t (M,): L (M, p), dL/dt (M, p) and the node
    derivatives L_j'(t_j) = sum_{k != j} 1 / (t_j − t_k) (M, p)."""
    p = tw.shape[1]
    dt = t[:, None] - tw  # (M, p): t − t_k
    den = tw[:, :, None] - tw[:, None, :]  # (M, p, p): t_j − t_k
    eye = np.eye(p, dtype=bool)
    den_safe = np.where(eye, 1.0, den)
    ratio = np.where(eye[None], 1.0, dt[:, None, :] / den_safe)  # (t − t_k) / (t_j − t_k)
    L = np.prod(ratio, axis=2)
    dL = np.zeros_like(L)
    for m in range(p):
        others = ratio.copy()
        others[:, :, m] = 1.0
        term = np.prod(others, axis=2) / den_safe[:, :, m]
        term[:, m] = 0.0
        dL += term
    node_d = np.sum(np.where(eye[None], 0.0, 1.0 / den_safe), axis=2)
    return L, dL, node_d


#: query times per block (bounds the (M, p, p) temporaries)
_CHUNK = 65536


def interpolate(
    method: str,
    degree: int,
    t_nodes: FloatArray,
    r_nodes: FloatArray,
    v_nodes: FloatArray,
    t: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Positions and velocities (M, 3) at times t from sorted nodes (n,), (n, 3), (n, 3).

    Node times are taken relative to each window's first node, which keeps the basis
    well conditioned whatever the epoch.
    """
    points = min(window_points(method, degree), t_nodes.size)
    r = np.empty((t.size, 3))
    v = np.empty((t.size, 3))
    for a in range(0, t.size, _CHUNK):
        b = min(a + _CHUNK, t.size)
        r[a:b], v[a:b] = _chunk(method, points, t_nodes, r_nodes, v_nodes, t[a:b])
    return r, v


def _chunk(
    method: str,
    points: int,
    t_nodes: FloatArray,
    r_nodes: FloatArray,
    v_nodes: FloatArray,
    t: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    idx = _windows(t_nodes, t, points)
    t0 = t_nodes[idx[:, 0]]
    tw = t_nodes[idx] - t0[:, None]
    tq = t - t0
    rw, vw = r_nodes[idx], v_nodes[idx]  # (M, p, 3)
    if method == "LAGRANGE" or points < 2:
        L = _lagrange_basis(t_nodes, idx[:, 0], tw, tq)
        return np.einsum("mp,mpk->mk", L, rw), np.einsum("mp,mpk->mk", L, vw)
    L, dL, node_d = _basis(tw, tq)
    x = tq[:, None] - tw  # t − t_j
    a = 1.0 - 2.0 * x * node_d
    L2 = L * L
    h = a * L2
    k = x * L2
    dh = -2.0 * node_d * L2 + a * 2.0 * L * dL
    dk = L2 + x * 2.0 * L * dL
    r = np.einsum("mp,mpk->mk", h, rw) + np.einsum("mp,mpk->mk", k, vw)
    v = np.einsum("mp,mpk->mk", dh, rw) + np.einsum("mp,mpk->mk", dk, vw)
    return r, v
