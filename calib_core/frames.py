"""Reference frames, rotations and attitude conventions.

Conventions (docs/methods.md, "Units, frames and conventions"):

- ECI is TEME, the frame of SGP4 output (true equator, mean equinox of date).
- ECEF is obtained from TEME by the Greenwich mean sidereal time rotation (IAU-82), polar motion
  ignored and UT1 = UTC (Vallado, *Fundamentals of Astrodynamics and Applications*, 4th ed.,
  eq. 3-47; Vallado et al. 2006, AIAA 2006-6753, "Revisiting Spacetrack Report #3").
- Vectors are arrays of shape (N, 3). A frame is given by a "rows" matrix M of shape (N, 3, 3)
  whose rows are the frame's unit axes expressed in the reference frame (usually ECI), so that
  ``v_frame = M @ v_ref`` (:func:`matvec`) and ``v_ref = M.T @ v_frame`` (:func:`matTvec`).
- Attitude quaternions are (w, x, y, z), scalar first, of the rotation R that takes body
  components to ECI components, ``v_eci = R @ v_body``; R is
  ``scipy.spatial.transform.Rotation.from_quat([qx, qy, qz, qw]).as_matrix()``. In the rows
  language, R is the rows matrix of ECI relative to the body, and ``R.T`` holds the body axes in
  ECI (the attitude's rows matrix, as returned by :func:`lvlh_rows`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._arrays import FloatArray
from .constants import DAYS_PER_JULIAN_CENTURY, JD_J2000, SECONDS_PER_DAY, TWO_PI
from .timeutil import unix_to_jd

__all__ = [
    "ecef_to_spherical",
    "ecef_to_teme",
    "gmst_rad",
    "lvlh_components",
    "lvlh_rows",
    "matTvec",
    "matvec",
    "quat_components_body_to_eci",
    "quat_to_rows_body_to_eci",
    "rows_to_quat_wxyz",
    "small_rotation_rows",
    "spherical_to_ecef_vectors",
    "sun_pointing_rows",
    "teme_to_ecef",
    "teme_to_ecef_rows",
]

# |n x z| below which the Sun-pointing x axis is undefined (Sun along the orbit normal).
_DEGENERATE_CROSS = 1e-9


def _vectors(v: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(v, dtype=np.float64)
    if a.ndim == 1:
        a = a[np.newaxis, :]
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3) or (3,), got {np.shape(v)}")
    return a


def _times(t_unix: ArrayLike) -> FloatArray:
    t = np.atleast_1d(np.asarray(t_unix, dtype=np.float64))
    if t.ndim != 1:
        raise ValueError(f"t_unix must be a scalar or a 1-D array, got shape {t.shape}")
    return t


def _unit(a: FloatArray) -> FloatArray:
    out: FloatArray = a / np.linalg.norm(a, axis=-1, keepdims=True)
    return out


def _stack_rows(x: FloatArray, y: FloatArray, z: FloatArray) -> FloatArray:
    out = np.empty((*x.shape[:-1], 3, x.shape[-1]))
    out[..., 0, :] = x
    out[..., 1, :] = y
    out[..., 2, :] = z
    return out


def matvec(M: ArrayLike, v: ArrayLike) -> FloatArray:
    """Batched ``M @ v``: M (N, 3, 3) or (3, 3), v (N, 3) or (3,), broadcast to (N, 3)."""
    out: FloatArray = np.einsum("...ij,...j->...i", np.asarray(M, np.float64), np.asarray(v))
    return out


def matTvec(M: ArrayLike, v: ArrayLike) -> FloatArray:
    """Batched ``M.T @ v``: M (N, 3, 3) or (3, 3), v (N, 3) or (3,), broadcast to (N, 3)."""
    out: FloatArray = np.einsum("...ji,...j->...i", np.asarray(M, np.float64), np.asarray(v))
    return out


# --------------------------------------------------------------------------- Earth rotation


def gmst_rad(t_unix: ArrayLike) -> FloatArray:
    """Greenwich mean sidereal time, IAU-82, rad in [0, 2π), same shape as ``t_unix``.

    Vallado (2013) eq. 3-47 with T in Julian centuries of UT1 (= UTC here) from J2000:
    θ = 67310.54841 s + (876600 h + 8640184.812866 s)·T + 0.093104 s·T² − 6.2e-6 s·T³.
    The 876600 h·T term equals 86400 s × (days since J2000) and is reduced modulo one day
    exactly, which keeps full float64 precision.
    """
    jd, fr = unix_to_jd(t_unix)
    days = jd - JD_J2000  # a half-integer, exact
    t_cent = (days + fr) / DAYS_PER_JULIAN_CENTURY
    frac_day = np.mod(days, 1.0) + fr
    theta_s = (
        67310.54841
        + SECONDS_PER_DAY * frac_day
        + (8640184.812866 + (0.093104 - 6.2e-6 * t_cent) * t_cent) * t_cent
    )
    out: FloatArray = np.mod(theta_s * (TWO_PI / SECONDS_PER_DAY), TWO_PI)
    return out


def teme_to_ecef_rows(t_unix: ArrayLike) -> FloatArray:
    """Rows matrix (N, 3, 3) of the ECEF axes in TEME: ``r_ecef = M @ r_teme`` (R3(GMST))."""
    theta = gmst_rad(_times(t_unix))
    c, s = np.cos(theta), np.sin(theta)
    zero, one = np.zeros_like(theta), np.ones_like(theta)
    return _stack_rows(
        np.stack([c, s, zero], axis=-1),
        np.stack([-s, c, zero], axis=-1),
        np.stack([zero, zero, one], axis=-1),
    )


def _broadcast_rotate(v: ArrayLike, t_unix: ArrayLike, transpose: bool) -> FloatArray:
    vec = _vectors(v, "v")
    theta = gmst_rad(_times(t_unix))
    if theta.size not in (1, vec.shape[0]) and vec.shape[0] != 1:
        raise ValueError(
            f"{vec.shape[0]} vectors and {theta.size} times: give one time, one vector, "
            "or as many times as vectors"
        )
    c, s = np.cos(theta), np.sin(theta)
    if transpose:
        s = -s
    x, y = vec[:, 0], vec[:, 1]
    z = np.broadcast_to(vec[:, 2], np.broadcast_shapes(x.shape, c.shape))
    return np.stack([c * x + s * y, c * y - s * x, z], axis=-1)


def teme_to_ecef(v_teme: ArrayLike, t_unix: ArrayLike) -> FloatArray:
    """Rotate vectors (N, 3) from TEME to ECEF (positions, fields; no ω×r velocity term).

    ``t_unix`` is one time (broadcast over all vectors) or N times.
    """
    return _broadcast_rotate(v_teme, t_unix, transpose=False)


def ecef_to_teme(v_ecef: ArrayLike, t_unix: ArrayLike) -> FloatArray:
    """Rotate vectors (N, 3) from ECEF to TEME (inverse of :func:`teme_to_ecef`)."""
    return _broadcast_rotate(v_ecef, t_unix, transpose=True)


# --------------------------------------------------------------------------- orbit frames


def lvlh_rows(r_km: ArrayLike, v_km_s: ArrayLike) -> FloatArray:
    """LVLH rows matrix (N, 3, 3) in ECI; also the nominal Earth-pointing body attitude.

    z = −r̂ (nadir), y = −unit(r × v) (minus the orbit normal), x = y × z (along-track: equal to
    v̂ for a circular orbit, within the flight-path angle otherwise). docs/methods.md.
    """
    r = _vectors(r_km, "r_km")
    v = _vectors(v_km_s, "v_km_s")
    z = -_unit(r)
    y = -_unit(np.cross(r, v))
    x = np.cross(y, z)
    return _stack_rows(x, y, z)


def sun_pointing_rows(r_km: ArrayLike, v_km_s: ArrayLike, sun_unit: ArrayLike) -> FloatArray:
    """Nominal Sun-pointing rows matrix (N, 3, 3) in ECI (SP attitude and SP frame).

    z = −ŝ (solar-array normal −z towards the Sun), x = unit(n̂ × z) with n̂ = unit(r × v),
    y = z × x. docs/methods.md. Where the Sun lies along the orbit normal (|n̂ × z| < 1e-9, x
    undefined) x falls back to unit(Z_eci × z), then to unit(X_eci × z); z is always −ŝ.
    """
    r = _vectors(r_km, "r_km")
    v = _vectors(v_km_s, "v_km_s")
    s = _vectors(sun_unit, "sun_unit")
    z = -_unit(np.broadcast_to(s, np.broadcast_shapes(s.shape, r.shape)))
    n = _unit(np.cross(r, v))
    x = np.cross(n, z)
    for axis in (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])):
        bad = np.linalg.norm(x, axis=-1) < _DEGENERATE_CROSS
        if not bad.any():
            break
        x[bad] = np.cross(axis, z[bad])
    x = _unit(x)
    y = np.cross(z, x)
    return _stack_rows(x, y, z)


# --------------------------------------------------------------------------- attitude


def quat_to_rows_body_to_eci(q_wxyz: ArrayLike) -> FloatArray:
    """Rotation matrices R (N, 3, 3) with ``v_eci = R @ v_body`` from quaternions (w, x, y, z).

    Same convention as ``Rotation.from_quat([qx, qy, qz, qw]).as_matrix()``; quaternions are
    normalised first.
    """
    q = np.asarray(q_wxyz, dtype=np.float64)
    if q.ndim == 1:
        q = q[np.newaxis, :]
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"q_wxyz must have shape (N, 4) or (4,), got {np.shape(q_wxyz)}")
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    out = np.empty((q.shape[0], 3, 3))  # filled in place: no stacking temporaries
    out[:, 0, 0] = 1.0 - 2.0 * (yy + zz)
    out[:, 0, 1] = 2.0 * (xy - wz)
    out[:, 0, 2] = 2.0 * (xz + wy)
    out[:, 1, 0] = 2.0 * (xy + wz)
    out[:, 1, 1] = 1.0 - 2.0 * (xx + zz)
    out[:, 1, 2] = 2.0 * (yz - wx)
    out[:, 2, 0] = 2.0 * (xz - wy)
    out[:, 2, 1] = 2.0 * (yz + wx)
    out[:, 2, 2] = 1.0 - 2.0 * (xx + yy)
    return out


def quat_components_body_to_eci(q_wxyz: FloatArray) -> FloatArray:
    """:func:`quat_to_rows_body_to_eci` channel-major: q (4, N) -> R (3, 3, N), each element a
    contiguous row (for vectorised per-component arithmetic). The same arithmetic, written
    into the rows in place (no temporaries per element)."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    n2 = q[0] * q[0]
    for c in range(1, 4):
        n2 += q[c] * q[c]
    q = q / np.sqrt(n2, out=n2)
    w, x, y, z = q[0], q[1], q[2], q[3]
    xx, yy, zz = x * x, y * y, z * z
    out = np.empty((3, 3, q.shape[1]))
    for i, (a, b) in enumerate(((yy, zz), (xx, zz), (xx, yy))):
        d = out[i, i]
        np.add(a, b, out=d)
        d *= 2.0
        np.subtract(1.0, d, out=d)  # 1 - 2 (a + b)
    # (j, k) gets 2 (p - s), (k, j) 2 (p + s)
    for p, s, (j, k) in ((x * y, w * z, (0, 1)), (x * z, w * y, (2, 0)), (y * z, w * x, (1, 2))):
        np.subtract(p, s, out=out[j, k])
        out[j, k] *= 2.0
        np.add(p, s, out=out[k, j])
        out[k, j] *= 2.0
    return out


def lvlh_components(r_km: FloatArray, v_km_s: FloatArray) -> FloatArray:
    """:func:`lvlh_rows` channel-major: r, v (3, N) -> rows (3, 3, N), computed into the rows
    in place."""
    n = r_km.shape[1]
    out = np.empty((3, 3, n))
    tmp = np.empty(n)

    def cross(a: FloatArray, b: FloatArray, dst: FloatArray) -> None:
        for c, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
            np.multiply(a[i], b[j], out=dst[c])
            np.multiply(a[j], b[i], out=tmp)
            dst[c] -= tmp

    def minus_unit(a: FloatArray, dst: FloatArray) -> None:
        norm = a[0] * a[0]
        for c in (1, 2):
            np.multiply(a[c], a[c], out=tmp)
            norm += tmp
        np.sqrt(norm, out=norm)
        np.divide(a, np.negative(norm, out=norm), out=dst)  # a / -|a| = -(a / |a|) exactly

    minus_unit(r_km, out[2])  # z = -r / |r|
    cross(r_km, v_km_s, out[0])  # r x v, in x's rows until x is made
    minus_unit(out[0], out[1])  # y = -unit(r x v)
    cross(out[1], out[2], out[0])  # x = y x z
    return out


def rows_to_quat_wxyz(R: ArrayLike) -> FloatArray:
    """Quaternions (N, 4), (w, x, y, z) with w ≥ 0, of rotation matrices R (v_eci = R @ v_body).

    The inverse of :func:`quat_to_rows_body_to_eci`. For an attitude given as a rows matrix M
    (rows = body axes in ECI, e.g. :func:`lvlh_rows`), pass ``R = M.swapaxes(-1, -2)``.
    Shepperd's method (the largest of 4w², 4x², 4y², 4z² sets the pivot), vectorised.
    """
    m = np.asarray(R, dtype=np.float64)
    if m.ndim == 2:
        m = m[np.newaxis]
    if m.ndim != 3 or m.shape[1:] != (3, 3):
        raise ValueError(f"R must have shape (N, 3, 3) or (3, 3), got {np.shape(R)}")
    r00, r01, r02 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    r10, r11, r12 = m[:, 1, 0], m[:, 1, 1], m[:, 1, 2]
    r20, r21, r22 = m[:, 2, 0], m[:, 2, 1], m[:, 2, 2]
    # K = 4 q qᵀ in the order (w, x, y, z)
    k = np.empty((m.shape[0], 4, 4))
    k[:, 0, 0] = 1.0 + r00 + r11 + r22
    k[:, 1, 1] = 1.0 + r00 - r11 - r22
    k[:, 2, 2] = 1.0 - r00 + r11 - r22
    k[:, 3, 3] = 1.0 - r00 - r11 + r22
    k[:, 0, 1] = k[:, 1, 0] = r21 - r12
    k[:, 0, 2] = k[:, 2, 0] = r02 - r20
    k[:, 0, 3] = k[:, 3, 0] = r10 - r01
    k[:, 1, 2] = k[:, 2, 1] = r01 + r10
    k[:, 1, 3] = k[:, 3, 1] = r02 + r20
    k[:, 2, 3] = k[:, 3, 2] = r12 + r21
    pivot = np.argmax(np.diagonal(k, axis1=1, axis2=2), axis=1)
    q = np.take_along_axis(k, pivot[:, None, None], axis=2)[:, :, 0]
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    out: FloatArray = np.where(q[:, :1] < 0.0, -q, q)
    return out


def small_rotation_rows(angles_rad: ArrayLike) -> FloatArray:
    """Rotation matrices (N, 3, 3) of rotation vectors φ (N, 3), rad (Rodrigues' formula).

    R = I + (sin θ/θ)[φ]× + ((1 − cos θ)/θ²)[φ]×², θ = |φ|; same as
    ``Rotation.from_rotvec(φ).as_matrix()``. Series expansions keep θ → 0 exact.
    """
    phi = _vectors(angles_rad, "angles_rad")
    theta2 = np.einsum("ij,ij->i", phi, phi)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    # [φ]×² = φφᵀ − θ² I, so R = (1 − bθ²) I + a [φ]× + b φφᵀ
    out: FloatArray = (b[:, None, None] * phi[:, :, None]) * phi[:, None, :]
    diag = 1.0 - b * theta2
    for i in range(3):
        out[:, i, i] += diag
    ax, ay, az = a * phi[:, 0], a * phi[:, 1], a * phi[:, 2]
    out[:, 0, 1] -= az
    out[:, 1, 0] += az
    out[:, 0, 2] += ay
    out[:, 2, 0] -= ay
    out[:, 1, 2] -= ax
    out[:, 2, 1] += ax
    return out


# --------------------------------------------------------------------------- spherical


def ecef_to_spherical(r_ecef_km: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Geocentric spherical coordinates of ECEF positions (N, 3), km.

    Returns (r_km, colat_rad in [0, π], lon_rad in (−π, π]), each (N,); the poles give a
    colatitude of exactly 0 or π and longitude atan2(y, x) (0 on the axis).
    """
    r = _vectors(r_ecef_km, "r_ecef_km")
    x, y, z = r[:, 0], r[:, 1], r[:, 2]
    rho = np.hypot(x, y)
    return np.sqrt(rho * rho + z * z), np.arctan2(rho, z), np.arctan2(y, x)


def spherical_to_ecef_vectors(
    b_r: ArrayLike,
    b_theta: ArrayLike,
    b_phi: ArrayLike,
    colat_rad: ArrayLike,
    lon_rad: ArrayLike,
) -> FloatArray:
    """ECEF vectors (N, 3) from local spherical components (r up, θ south, φ east).

    e_r = (sinθ cosφ, sinθ sinφ, cosθ), e_θ = (cosθ cosφ, cosθ sinφ, −sinθ),
    e_φ = (−sinφ, cosφ, 0); finite at the poles (θ = 0, π) for any longitude.
    """
    br, bt, bp, th, ph = np.broadcast_arrays(
        *(
            np.atleast_1d(np.asarray(a, dtype=np.float64))
            for a in (b_r, b_theta, b_phi, colat_rad, lon_rad)
        )
    )
    st, ct, sp, cp = np.sin(th), np.cos(th), np.sin(ph), np.cos(ph)
    return np.stack(
        [
            br * st * cp + bt * ct * cp - bp * sp,
            br * st * sp + bt * ct * sp + bp * cp,
            br * ct - bt * st,
        ],
        axis=-1,
    )
