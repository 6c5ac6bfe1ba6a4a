"""Analytic solar ephemeris in TEME (the frame of SGP4 output).

The apparent geocentric Sun (annual aberration included), by Meeus, *Astronomical Algorithms*,
2nd ed. (1998), ch. 25 ("higher accuracy") with ch. 22 and 32, from VSOP87D (Bretagnon &
Francou 1988, A&A 202, 309) as truncated in Meeus App. III; converted from the true equinox of
date to TEME's mean equinox by the equation of the equinoxes (Vallado et al. 2006, AIAA
2006-6753). Times are Unix seconds UTC (TT = UTC + 69.184 s). Agrees with IAU 2006/2000A to a
few arcsec over 1990-2050 (tests/core/test_sun.py). Details: docs/methods_derivations.md, "Solar
ephemeris".
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._arrays import FloatArray
from .constants import AU_KM, DEG_TO_RAD, TWO_PI
from .timeutil import julian_centuries_j2000

__all__ = ["sun_position_teme_km", "sun_right_ascension_rad", "sun_unit_teme"]

#: TT - UTC, s: 32.184 s + 37 leap seconds (IERS Bulletin C; unchanged since 2017-01-01).
_TT_MINUS_UTC_S = 69.184

#: Grid step for large requests, s (the Sun moves 0.0069 deg in 600 s).
_GRID_STEP_S = 600.0

_ARCSEC_TO_RAD = DEG_TO_RAD / 3600.0


def _series(*blocks: str) -> tuple[FloatArray, ...]:
    """VSOP87 blocks of "A B C" triples: A in 1e-8 rad or 1e-8 AU, B in rad, C in rad/millennium."""
    return tuple(
        np.array(b.replace("|", " ").split(), dtype=np.float64).reshape(-1, 3) for b in blocks
    )


# Earth, VSOP87D truncated (Meeus 1998, App. III): L0..L5, B0..B1, R0..R4.
_VSOP_L = _series(
    """
    175347046 0 0 | 3341656 4.6692568 6283.07585 | 34894 4.6261 12566.1517 | 3497 2.7441 5753.3849
    3418 2.8289 3.5231 | 3136 3.6277 77713.7715 | 2676 4.4181 7860.4194 | 2343 6.1352 3930.2097
    1324 0.7425 11506.7698 | 1273 2.0371 529.691 | 1199 1.1096 1577.3435 | 990 5.233 5884.927
    902 2.045 26.298 | 857 3.508 398.149 | 780 1.179 5223.694 | 753 2.533 5507.553
    505 4.583 18849.228 | 492 4.205 775.523 | 357 2.92 0.067 | 317 5.849 11790.629
    284 1.899 796.298 | 271 0.315 10977.079 | 243 0.345 5486.778 | 206 4.806 2544.314
    205 1.869 5573.143 | 202 2.458 6069.777 | 156 0.833 213.299 | 132 3.411 2942.463
    126 1.083 20.775 | 115 0.645 0.98 | 103 0.636 4694.003 | 102 0.976 15720.839
    102 4.267 7.114 | 99 6.21 2146.17 | 98 0.68 155.42 | 86 5.98 161000.69
    85 1.3 6275.96 | 85 3.67 71430.7 | 80 1.81 17260.15 | 79 3.04 12036.46
    75 1.76 5088.63 | 74 3.5 3154.69 | 74 4.68 801.82 | 70 0.83 9437.76
    62 3.98 8827.39 | 61 1.82 7084.9 | 57 2.78 6286.6 | 56 4.39 14143.5
    56 3.47 6279.55 | 52 0.19 12139.55 | 52 1.33 1748.02 | 51 0.28 5856.48
    49 0.49 1194.45 | 41 5.37 8429.24 | 41 2.4 19651.05 | 39 6.17 10447.39
    37 6.04 10213.29 | 37 2.57 1059.38 | 36 1.71 2352.87 | 36 1.78 6812.77
    33 0.59 17789.85 | 30 0.44 83996.85 | 30 2.74 1349.87 | 25 3.16 4690.48
    """,
    """
    628331966747 0 0 | 206059 2.678235 6283.07585 | 4303 2.6351 12566.1517 | 425 1.59 3.523
    119 5.796 26.298 | 109 2.966 1577.344 | 93 2.59 18849.23 | 72 1.14 529.69
    68 1.87 398.15 | 67 4.41 5507.55 | 59 2.89 5223.69 | 56 2.17 155.42
    45 0.4 796.3 | 36 0.47 775.52 | 29 2.65 7.11 | 21 5.34 0.98
    19 1.85 5486.78 | 19 4.97 213.3 | 17 2.99 6275.96 | 16 0.03 2544.31
    16 1.43 2146.17 | 15 1.21 10977.08 | 12 2.83 1748.02 | 12 3.26 5088.63
    12 5.27 1194.45 | 12 2.08 4694 | 11 0.77 553.57 | 10 1.3 6286.6
    10 4.24 1349.87 | 9 2.7 242.73 | 9 5.64 951.72 | 8 5.3 2352.87
    6 2.65 9437.76 | 6 4.67 4690.48
    """,
    """
    52919 0 0 | 8720 1.0721 6283.0758 | 309 0.867 12566.152 | 27 0.05 3.52
    16 5.19 26.3 | 16 3.68 155.42 | 10 0.76 18849.23 | 9 2.06 77713.77
    7 0.83 775.52 | 5 4.66 1577.34 | 4 1.03 7.11 | 4 3.44 5573.14
    3 5.14 796.3 | 3 6.05 5507.55 | 3 1.19 242.73 | 3 6.12 529.69
    3 0.31 398.15 | 3 2.28 553.57 | 2 4.38 5223.69 | 2 3.75 0.98
    """,
    """
    289 5.844 6283.076 | 35 0 0 | 17 5.49 12566.15 | 3 5.2 155.42
    1 4.72 3.52 | 1 5.3 18849.23 | 1 5.97 242.73
    """,
    """
    114 3.142 0 | 8 4.13 6283.08 | 1 3.84 12566.15
    """,
    """
    1 3.14 0
    """,
)
_VSOP_B = _series(
    """
    280 3.199 84334.662 | 102 5.422 5507.553 | 80 3.88 5223.69 | 44 3.7 2352.87
    32 4 1577.34
    """,
    """
    9 3.9 5507.55 | 6 1.73 5223.69
    """,
)
_VSOP_R = _series(
    """
    100013989 0 0 | 1670700 3.0984635 6283.07585 | 13956 3.05525 12566.1517 | 3084 5.1985 77713.7715
    1628 1.1739 5753.3849 | 1576 2.8469 7860.4194 | 925 5.453 11506.77 | 542 4.564 3930.21
    472 3.661 5884.927 | 346 0.964 5507.553 | 329 5.9 5223.694 | 307 0.299 5573.143
    243 4.273 11790.629 | 212 5.847 1577.344 | 186 5.022 10977.079 | 175 3.012 18849.228
    110 5.055 5486.778 | 98 0.89 6069.78 | 86 5.69 15720.84 | 86 1.27 161000.69
    65 0.27 17260.15 | 63 0.92 529.69 | 57 2.01 83996.85 | 56 5.24 71430.7
    49 3.25 2544.31 | 47 2.58 775.52 | 45 5.54 9437.76 | 43 6.01 6275.96
    39 5.36 4694 | 38 2.39 8827.39 | 37 0.83 19651.05 | 37 4.9 12139.55
    36 1.67 12036.46 | 35 1.84 2942.46 | 33 0.24 7084.9 | 32 0.18 5088.63
    32 1.78 398.15 | 28 1.21 6286.6 | 28 1.9 6279.55 | 26 4.59 10447.39
    """,
    """
    103019 1.10749 6283.07585 | 1721 1.0644 12566.1517 | 702 3.142 0 | 32 1.02 18849.23
    31 2.84 5507.55 | 25 1.32 5223.69 | 18 1.42 1577.34 | 10 5.91 10977.08
    9 1.42 6275.96 | 9 0.27 5486.78
    """,
    """
    4359 5.7846 6283.0758 | 124 5.579 12566.152 | 12 3.14 0 | 9 3.63 77713.77
    6 1.87 5573.14 | 3 5.47 18849.23
    """,
    """
    145 4.273 6283.076 | 7 3.92 12566.15
    """,
    """
    4 2.56 6283.08
    """,
)


def _vsop(series: tuple[FloatArray, ...], tau: FloatArray) -> FloatArray:
    """Σ_k τ^k Σ_i A_i cos(B_i + C_i τ), scaled by 1e-8 (τ in Julian millennia TT)."""
    total = np.zeros_like(tau)
    for terms in reversed(series):
        a, b, c = terms[:, 0], terms[:, 1], terms[:, 2]
        total = total * tau + np.cos(b + c * tau[:, np.newaxis]) @ a
    out: FloatArray = total * 1e-8
    return out


def _sun_tod(t: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Apparent Sun at Unix times t (N,): (TEME unit vectors (N, 3), distance (N,) in AU)."""
    T = julian_centuries_j2000(t + _TT_MINUS_UTC_S)  # Julian centuries TT from J2000
    tau = T / 10.0
    # geocentric ecliptic coordinates of date (Meeus ch. 25, higher accuracy)
    theta = _vsop(_VSOP_L, tau) + np.pi
    beta = -_vsop(_VSOP_B, tau)
    r_au = _vsop(_VSOP_R, tau)
    # FK5 correction (Meeus ch. 32)
    lam1 = theta - (1.397 + 0.00031 * T) * T * DEG_TO_RAD
    theta = theta - 0.09033 * _ARCSEC_TO_RAD
    beta = beta + 0.03916 * (np.cos(lam1) - np.sin(lam1)) * _ARCSEC_TO_RAD
    # nutation, four largest IAU 1980 terms (Meeus ch. 22; arguments in degrees, terms in ")
    om = (125.04452 - 1934.136261 * T) * DEG_TO_RAD
    lsun = (280.4665 + 36000.7698 * T) * DEG_TO_RAD
    lmoon = (218.3165 + 481267.8813 * T) * DEG_TO_RAD
    dpsi = (
        -17.20 * np.sin(om)
        - 1.32 * np.sin(2.0 * lsun)
        - 0.23 * np.sin(2.0 * lmoon)
        + 0.21 * np.sin(2.0 * om)
    ) * _ARCSEC_TO_RAD
    deps = (
        9.20 * np.cos(om)
        + 0.57 * np.cos(2.0 * lsun)
        + 0.10 * np.cos(2.0 * lmoon)
        - 0.09 * np.cos(2.0 * om)
    ) * _ARCSEC_TO_RAD
    # IAU 1980 mean obliquity (Meeus ch. 22)
    eps0 = (84381.448 + (-46.8150 + (-0.00059 + 0.001813 * T) * T) * T) * _ARCSEC_TO_RAD
    eps = eps0 + deps
    lam = theta + dpsi - 20.4898 / r_au * _ARCSEC_TO_RAD  # apparent longitude (Meeus 25.10)
    cb, sb, cl, sl = np.cos(beta), np.sin(beta), np.cos(lam), np.sin(lam)
    ce, se = np.cos(eps), np.sin(eps)
    x_tod = cb * cl
    y_tod = cb * sl * ce - sb * se
    z_tod = cb * sl * se + sb * ce
    # TOD -> TEME: rotate about z by the equation of the equinoxes
    eqeq = dpsi * np.cos(eps0)
    cq, sq = np.cos(eqeq), np.sin(eqeq)
    unit = np.stack([cq * x_tod + sq * y_tod, -sq * x_tod + cq * y_tod, z_tod], axis=-1)
    return unit, r_au


def _sun(t_unix: ArrayLike) -> tuple[FloatArray, FloatArray]:
    t = np.atleast_1d(np.asarray(t_unix, dtype=np.float64))
    if t.ndim != 1:
        raise ValueError(f"t_unix must be a scalar or a 1-D array, got shape {t.shape}")
    if t.size == 0:
        return np.empty((0, 3)), np.empty(0)
    k = np.floor(t / _GRID_STEP_S)
    k0 = k.min()
    n_nodes = int(k.max() - k0) + 2
    if n_nodes >= t.size:
        return _sun_tod(t)
    unit_n, r_n = _sun_tod((k0 + np.arange(n_nodes)) * _GRID_STEP_S)
    i = (k - k0).astype(np.intp)
    f = t / _GRID_STEP_S - k
    u = unit_n[i] + f[:, np.newaxis] * np.diff(unit_n, axis=0)[i]
    u /= np.sqrt(np.einsum("ij,ij->i", u, u))[:, np.newaxis]
    r = r_n[i] + f * np.diff(r_n)[i]
    return u, r


def sun_unit_teme(t_unix: ArrayLike) -> FloatArray:
    """Unit vectors (N, 3) from the Earth's centre towards the apparent Sun, TEME."""
    return _sun(t_unix)[0]


def sun_position_teme_km(t_unix: ArrayLike) -> FloatArray:
    """Geocentric position (N, 3) of the apparent Sun, TEME, km."""
    unit, r_au = _sun(t_unix)
    out: FloatArray = unit * (r_au * AU_KM)[:, np.newaxis]
    return out


def sun_right_ascension_rad(t_unix: ArrayLike) -> FloatArray:
    """Right ascension (N,) of the apparent Sun in TEME (from the mean equinox), rad in [0, 2π)."""
    s = _sun(t_unix)[0]
    out: FloatArray = np.mod(np.arctan2(s[:, 1], s[:, 0]), TWO_PI)
    return out
