"""The orbit-frame field of ``orbit_geometry`` as a Fourier series, for windows with gaps.

Seen in a mode's transformation frame, the geomagnetic field along a near-circular orbit is a
smooth function F(u, lambda) of the argument of latitude u and the Earth-fixed longitude of
the ascending node lambda (the orbit ring turns under the Earth once a day). For the EP
along-track component, F (weighted by dl/du) has zero mean over u at every lambda: it is the
line integral of a curl-free field around the closed ring. Per mode and frame component k

    w (T b)_k + sum_{1 <= n <= N, |m| <= M} (a_nm cos(n u + m lambda) + s_nm sin(...)),

w = (dl/du) / mean (EP; 1 for SP), b a quadratic in time, is fitted by least squares on the
<= 10 s geometry grid of the windows; the harmonic part P (no n = 0 term, so it cannot absorb
the bias) is what a window average subtracts before it is a row of the solve, for the
measured field and the IGRF-14 reference alike. Then a gap inside an orbit removes those
samples' weight instead of leaving the orbit-periodic field in the mean, and the part of the
Earth-rotation residual that the series describes goes too. Fields nT, angles rad, times Unix
s. The derivation and the figures: docs/methods.md, "orbit_geometry"; used by
:mod:`calib_core._orbit_windows`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ._arrays import FloatArray
from .frames import gmst_rad

#: harmonics in u (1..N) and in lambda (-M..M): on a 3-day, 30 %-gap EP set the along-track
#: geometric residual is 35 nT with (4, 2), 2 nT with (6, 4), 0.6 nT with (8, 4)
N_U = 8
M_LAMBDA = 4
#: fewer harmonics in lambda tried in turn where M_LAMBDA inflates the bias variance (arcs
#: shorter than a day: 12 h with gaps take 1, 3 h take 0)
M_LAMBDAS = (M_LAMBDA, 2, 1, 0)
#: degree of the time polynomial of the bias inside the harmonic fit
FIT_DEGREE = 2
#: the harmonics are used only when they leave the bias determined: the variance of a bias
#: polynomial coefficient grows by at most this factor against a fit without them (1-day,
#: 30 %-gap EP data: 2.1 with M_LAMBDA; an unresolvable set of harmonics gives 10^2-10^6) ...
MAX_VARIANCE_INFLATION = 3.0
#: ... and the grid holds at least this many points per unknown
MIN_POINTS_PER_UNKNOWN = 10
#: an orbit window is used when its data cover at least this fraction of the orbit
MIN_COVERAGE = 0.5


def node_angles(r_km: FloatArray, v_km_s: FloatArray, t_unix: FloatArray) -> FloatArray:
    """(n, 2): argument of latitude u and Earth-fixed longitude of the ascending node, rad."""
    h = np.cross(r_km, v_km_s)
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    node = np.cross(np.array([0.0, 0.0, 1.0]), h)
    node /= np.maximum(np.linalg.norm(node, axis=1, keepdims=True), 1e-12)
    q = np.cross(h, node)
    u = np.arctan2(np.einsum("ij,ij->i", r_km, q), np.einsum("ij,ij->i", r_km, node))
    lam = np.arctan2(node[:, 1], node[:, 0]) - gmst_rad(t_unix)
    return np.column_stack([u, lam])


def line_weight(r_km: FloatArray, v_km_s: FloatArray, earth: bool) -> FloatArray:
    """dl/du normalised to mean 1 (EP: |v| / du/dt), ones for SP."""
    if not earth:
        return np.ones(r_km.shape[0])
    h = np.linalg.norm(np.cross(r_km, v_km_s), axis=1)
    w = np.linalg.norm(v_km_s, axis=1) * np.einsum("ij,ij->i", r_km, r_km) / h
    return np.asarray(w / np.mean(w), dtype=np.float64)


def harmonic_columns(angles: FloatArray, n_u: int, m_lambda: int) -> FloatArray:
    """(n, 2 n_u (2 m_lambda + 1)) cos and sin of n u + m lambda, n >= 1 (m-major, from
    powers of exp(i u) and exp(i lambda): two complex exponentials per point)."""
    eu = np.exp(1j * angles[:, 0])[:, None] ** np.arange(1, n_u + 1)[None, :]  # (n, N)
    el = np.exp(1j * angles[:, 1])[:, None] ** np.arange(-m_lambda, m_lambda + 1)[None, :]
    z = (el[:, :, None] * eu[:, None, :]).reshape(angles.shape[0], -1)  # (n, (2M+1) N)
    return np.hstack([z.real, z.imag])


@dataclass
class HarmonicFit:
    """The fitted design of one mode; :meth:`parts` gives P / w at the grid points."""

    index: NDArray[np.intp]  # the grid's sample indices (into the context)
    weight: FloatArray  # (n,) w
    harmonics: FloatArray  # (n, p_h) H
    #: bias columns of each frame component (n, n_b): one block shared by the three (T = I)
    #: or one per component; and the pseudo-inverse of each [B_k, H] normal matrix
    bias: list[FloatArray]
    normal_inv: list[FloatArray]
    m_lambda: int  # harmonics in lambda used
    variance_inflation: float = 0.0
    #: what the grid's geometry gave the fit, for its later users
    #: (:func:`calib_core._orbit_fp.field_proportional`): T (n, 3, 3) body -> frame (None for
    #: T = I) and IGRF-14 (n, 3), ECI, when computed for exactly these points (else None)
    frame_T: FloatArray | None = None
    b_ref_eci_nT: FloatArray | None = None

    def parts(self, fields: list[FloatArray]) -> list[FloatArray]:
        """Each field's harmonic part (divided by w) at the grid points, (n, 3) frame
        components, fitted jointly with the bias polynomial (normal equations; H^T Z and
        H c once for all fields and components)."""
        nf = len(fields)
        Z = np.stack([self.weight[:, None] * f for f in fields], axis=2)  # (n, 3, nf)
        H = self.harmonics
        HtZ = (H.T @ Z.reshape(Z.shape[0], -1)).reshape(H.shape[1], 3, nf)
        coef = np.empty((H.shape[1], 3, nf))
        for k in range(3):
            B = self.bias[min(k, len(self.bias) - 1)]
            Ninv = self.normal_inv[min(k, len(self.normal_inv) - 1)]
            rhs = np.vstack([B.T @ Z[:, k, :], HtZ[:, k, :]])
            coef[:, k, :] = (Ninv @ rhs)[B.shape[1] :]
        P = (H @ coef.reshape(H.shape[1], -1)).reshape(-1, 3, nf) / self.weight[:, None, None]
        return [np.ascontiguousarray(P[:, :, i]) for i in range(nf)]


def fit_design(
    index: NDArray[np.intp],
    t_unix: FloatArray,
    angles: FloatArray,
    weight: FloatArray,
    T: FloatArray | None,
) -> HarmonicFit | None:
    """The design of one mode's grid (T: (n, 3, 3) body -> frame, None for T = I) with the
    most harmonics in lambda (:data:`M_LAMBDAS`, fewer on arcs shorter than a day, whose
    node longitudes the data cannot resolve) that leave the bias determined: at least
    :data:`MIN_POINTS_PER_UNKNOWN` points per unknown and a variance inflation of the bias
    polynomial of at most :data:`MAX_VARIANCE_INFLATION`; None when none does."""
    n = t_unix.size
    n_poly = FIT_DEGREE + 1
    if n < 2 or np.ptp(t_unix) <= 0:
        return None
    tau = (t_unix - t_unix[-1]) / float(np.ptp(t_unix))
    B0 = weight[:, None] * tau[:, None] ** np.arange(n_poly)[None, :]
    B0_inv = np.diag(np.linalg.inv(B0.T @ B0))
    for m_lambda in M_LAMBDAS:
        if n < MIN_POINTS_PER_UNKNOWN * (2 * N_U * (2 * m_lambda + 1) + 3 * n_poly):
            continue
        H = harmonic_columns(angles, N_U, m_lambda)
        HtH = H.T @ H
        N0inv = _joint_inverse(B0, H, HtH)
        inflation = float(np.max(np.diag(N0inv)[:n_poly] / B0_inv))
        if not np.isfinite(inflation) or inflation > MAX_VARIANCE_INFLATION:
            continue
        if T is None:
            return HarmonicFit(index, weight, H, [B0], [N0inv], m_lambda, inflation)
        bias = [(T[:, k, :, None] * B0[:, None, :]).reshape(n, -1) for k in range(3)]
        inv = [_joint_inverse(B, H, HtH) for B in bias]
        return HarmonicFit(index, weight, H, bias, inv, m_lambda, inflation)
    return None


def _joint_inverse(B: FloatArray, H: FloatArray, HtH: FloatArray) -> FloatArray:
    BtH = B.T @ H
    N = np.block([[B.T @ B, BtH], [BtH.T, HtH]])
    return _pinv_sym(N)


def _pinv_sym(N: FloatArray) -> FloatArray:
    """Pseudo-inverse of a symmetric positive semi-definite matrix (eigenvalues below 1e-10
    of the largest dropped: harmonics the data cannot tell apart)."""
    vals, vecs = np.linalg.eigh(N)
    keep = vals > 1e-10 * float(np.max(vals))
    inv = np.zeros_like(vals)
    inv[keep] = 1.0 / vals[keep]
    return np.asarray((vecs * inv[None, :]) @ vecs.T, dtype=np.float64)
