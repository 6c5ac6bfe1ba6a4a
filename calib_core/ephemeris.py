"""Orbit ephemeris from TLEs (SGP4, TEME), orbit geometry helpers and TLE construction.

Conventions: times are float64 Unix seconds UTC; positions km and velocities km/s in TEME, the
frame SGP4 produces (Vallado et al. 2006, "Revisiting Spacetrack Report #3", AIAA 2006-6753);
vectors have shape (N, 3).
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sgp4.api import Satrec
from sgp4.earth_gravity import wgs72

from ._arrays import BoolArray, FloatArray
from .constants import (
    DEG_TO_RAD,
    MU_EARTH_KM3_S2,
    R_EARTH_EQUATORIAL_KM,
    SECONDS_PER_DAY,
    TWO_PI,
)
from .sun import sun_right_ascension_rad
from .timeutil import unix_to_jd
from .tle import Tle, parse_tle, tle_checksum

__all__ = [
    "make_tle",
    "orbit_phase_rad",
    "orbital_period_s",
    "propagate",
    "raan_for_ltan_deg",
    "sun_synchronous_inclination_deg",
]

#: Mean tropical year at J2000, days (Laskar 1986, A&A 157, 59).
_TROPICAL_YEAR_DAYS = 365.2421897

#: Grid steps tried for interpolated propagation, s (the largest whose ω_p·h fits is used).
_GRID_STEPS_S = (10.0, 5.0, 2.0, 1.0)
#: Largest perigee angular rate × step: 4-point Lagrange then errs < 1 cm and < 0.05 mm/s.
_MAX_RATE_STEP_RAD = 0.012
#: Fourth differences of the grid above which an interval is propagated directly (km, km/s).
_MAX_FOURTH_DIFF_KM = 5e-4
_MAX_FOURTH_DIFF_KM_S = 5e-7


def _times(t_unix: ArrayLike) -> FloatArray:
    t = np.atleast_1d(np.asarray(t_unix, dtype=np.float64))
    if t.ndim != 1:
        raise ValueError(f"t_unix must be a scalar or a 1-D array, got shape {t.shape}")
    return t


def _vectors(a: ArrayLike, name: str) -> FloatArray:
    v = np.asarray(a, dtype=np.float64)
    if v.ndim == 1:
        v = v[np.newaxis, :]
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3) or (3,), got {np.shape(a)}")
    return v


# --------------------------------------------------------------------------- propagation


def _sgp4(satrec: Satrec, t: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
    jd, fr = unix_to_jd(t)
    err, r, v = satrec.sgp4_array(jd, fr)
    return np.asarray(r), np.asarray(v), np.asarray(err) == 0


def _grid_step_s(satrec: Satrec) -> float:
    """Interpolation step from the angular rate at perigee, n (1+e)² / (1−e²)^(3/2)."""
    n_rad_s = float(satrec.no_kozai) / 60.0
    e = min(float(satrec.ecco), 0.99)
    rate = n_rad_s * (1.0 + e) ** 2 / (1.0 - e * e) ** 1.5
    for h in _GRID_STEPS_S:
        if rate * h <= _MAX_RATE_STEP_RAD:
            return h
    return _GRID_STEPS_S[-1]


def _propagate_one(satrec: Satrec, t: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
    """One element set at times t: direct SGP4, or SGP4 on a grid plus 4-point Lagrange.

    SGP4's velocity is not the exact derivative of its position (by ~30 mm/s in LEO, metres per
    second for Molniya orbits), so a Hermite interpolant built from both would carry that
    mismatch; positions and velocities are instead interpolated separately from their own grid
    values (cubic Lagrange through the four nodes around each sample).

    SGP4 itself is not always smooth: the deep-space Lyddane switch jumps by km (e.g. 1.7 km
    for Vallado's case 14128, 1,700 km for 20413) and decaying orbits diverge. Every interval
    whose 5-node fourth differences exceed 0.5 m or 0.5 mm/s (smooth orbits stay below 0.15 m
    and 0.3 mm/s at the chosen steps, and a jump J gives at least J) is propagated directly,
    as is every interval touching a node SGP4 rejects; so ``ok`` is exactly SGP4's verdict.
    """
    h = _grid_step_s(satrec)
    k = np.floor(t / h)
    k_first = float(k.min()) - 1.0
    n_nodes = int(k.max() - k_first) + 3
    if 2 * n_nodes > t.size or n_nodes < 5:
        return _sgp4(satrec, t)
    nodes: FloatArray = (k_first + np.arange(n_nodes, dtype=np.float64)) * h
    r_n, v_n, ok_n = _sgp4(satrec, nodes)
    f = np.concatenate([r_n, v_n], axis=1)  # (n_nodes, 6)
    fm1, f0, f1, f2 = f[:-3], f[1:-2], f[2:-1], f[3:]  # interval j uses nodes j .. j+3
    c1 = -fm1 / 3.0 - 0.5 * f0 + f1 - f2 / 6.0
    c2 = 0.5 * (fm1 + f1) - f0
    c3 = (f2 - fm1) / 6.0 + 0.5 * (f0 - f1)
    # smoothness: fourth differences over the 5-node windows w .. w+4 (NaN where SGP4 failed)
    d4 = np.abs(f[:-4] - 4.0 * f[1:-3] + 6.0 * f[2:-2] - 4.0 * f[3:-1] + f[4:])
    rough_w = ~(
        (d4[:, :3].max(axis=1) <= _MAX_FOURTH_DIFF_KM)
        & (d4[:, 3:].max(axis=1) <= _MAX_FOURTH_DIFF_KM_S)
    )
    direct_int = ~(ok_n[:-3] & ok_n[1:-2] & ok_n[2:-1] & ok_n[3:])
    direct_int[:-1] |= rough_w  # interval j lies in windows j-1 and j
    direct_int[1:] |= rough_w
    j = (k - k_first - 1.0).astype(np.intp)
    u = (t / h - k)[:, np.newaxis]

    def horner(cols: slice) -> FloatArray:
        out = np.take(c3[:, cols], j, axis=0)
        for c in (c2, c1, f0):
            out *= u
            out += np.take(c[:, cols], j, axis=0)
        return out

    r, v = horner(slice(0, 3)), horner(slice(3, 6))
    ok = np.ones(t.size, dtype=np.bool_)
    direct = direct_int[j]
    if direct.any():
        r[direct], v[direct], ok[direct] = _sgp4(satrec, t[direct])
    return r, v, ok


def _nearest_ranks(tles: Sequence[Tle], t: FloatArray) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Element sets sorted by epoch (``order``) and, per time, the rank in ``order`` of the
    nearest epoch (ties: the earlier)."""
    epochs = np.array([e.epoch_unix for e in tles])
    order = np.argsort(epochs, kind="stable")
    midpoints = 0.5 * (epochs[order][1:] + epochs[order][:-1])
    rank = np.searchsorted(midpoints, t, side="left")
    return order, rank


def nearest_element_set(tles: Sequence[Tle], t_unix: ArrayLike) -> NDArray[np.intp]:
    """(N,) index into ``tles`` of the element set :func:`propagate` uses at each time."""
    if not tles:
        raise ValueError("nearest_element_set needs at least one TLE")
    order, rank = _nearest_ranks(tles, _times(t_unix))
    out: NDArray[np.intp] = order[rank]
    return out


def propagate(tles: Sequence[Tle], t_unix: ArrayLike) -> tuple[FloatArray, FloatArray, BoolArray]:
    """TEME position (N, 3) km, velocity (N, 3) km/s and ``ok`` (N,) from SGP4 (WGS-72).

    Each sample uses the element set whose epoch is nearest (ties: the earlier epoch). ``ok``
    is False where SGP4 reports an error (decay, eccentricity out of range, ...); r and v are
    NaN there. Dense requests (more than two samples per grid step of 1-10 s, chosen from the
    perigee angular rate) are propagated on the grid and interpolated with 4-point Lagrange
    polynomials; intervals where SGP4 is not smooth (deep-space Lyddane switch, decay) are
    propagated directly. Against raw SGP4 the result differs by < 1 cm and < 0.05 mm/s
    (measured: ≤ 7 mm and ≤ 0.007 mm/s over Vallado's verification set;
    tests/core/test_ephemeris.py).
    """
    if not tles:
        raise ValueError("propagate needs at least one TLE")
    t = _times(t_unix)
    n = t.size
    if n == 0:
        return np.empty((0, 3)), np.empty((0, 3)), np.empty(0, dtype=np.bool_)
    if not np.all(np.isfinite(t)):
        raise ValueError("t_unix must be finite")
    if len(tles) == 1:
        return _propagate_one(tles[0].satrec, t)
    order, rank = _nearest_ranks(tles, t)
    if np.all(rank[1:] >= rank[:-1]):  # times in order: one contiguous run per element set
        cuts = np.flatnonzero(np.diff(rank)) + 1
        runs = zip(np.r_[0, cuts], np.r_[cuts, n], strict=True)
        parts = [_propagate_one(tles[int(order[rank[a]])].satrec, t[a:b]) for a, b in runs]
        return (
            np.concatenate([p[0] for p in parts]),
            np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]),
        )
    r = np.empty((n, 3))
    v = np.empty((n, 3))
    ok = np.empty(n, dtype=np.bool_)
    by_rank = np.argsort(rank, kind="stable")
    for sel in np.split(by_rank, np.flatnonzero(np.diff(rank[by_rank])) + 1):
        r[sel], v[sel], ok[sel] = _propagate_one(tles[int(order[rank[sel[0]]])].satrec, t[sel])
    return r, v, ok


# --------------------------------------------------------------------------- orbit geometry


def orbital_period_s(r_km: ArrayLike, v_km_s: ArrayLike) -> FloatArray:
    """Osculating Keplerian period (N,), s, from vis-viva: 1/a = 2/r − v²/μ, T = 2π √(a³/μ).

    μ = MU_EARTH_KM3_S2 (WGS-72). Unbound states (a ≤ 0) give NaN.
    """
    r = _vectors(r_km, "r_km")
    v = _vectors(v_km_s, "v_km_s")
    inv_a = 2.0 / np.linalg.norm(r, axis=1) - np.einsum("ij,ij->i", v, v) / MU_EARTH_KM3_S2
    a = np.where(inv_a > 0.0, 1.0 / np.where(inv_a > 0.0, inv_a, 1.0), np.nan)
    out: FloatArray = TWO_PI * np.sqrt(a**3 / MU_EARTH_KM3_S2)
    return out


def orbit_phase_rad(
    r_km: ArrayLike, v_km_s: ArrayLike, t_unix: ArrayLike | None = None
) -> FloatArray:
    """Unwrapped in-plane angle (N,), rad, travelled since the first sample (0 there).

    The cumulative sum of the signed angle between consecutive positions about the orbit
    normal unit(h_i + h_{i+1}), h = r × v: it increases monotonically for any orbit, so whole
    orbits are cut at multiples of 2π. Without ``t_unix``, a step is taken in [−π/2, 3π/2):
    gaps shorter than 3/4 of an orbit are handled. With ``t_unix`` (N,), whole revolutions
    missed in longer gaps are restored from the osculating mean motion (the step is the
    value nearest to n̄·Δt), so gaps of any length are handled.
    """
    r = _vectors(r_km, "r_km")
    v = _vectors(v_km_s, "v_km_s")
    if r.shape != v.shape:
        raise ValueError(f"r_km {r.shape} and v_km_s {v.shape} must have the same shape")
    n = r.shape[0]
    phase = np.zeros(n)
    if n < 2:
        return phase
    h = np.cross(r, v)
    normal = h[:-1] + h[1:]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    sin_part = np.einsum("ij,ij->i", np.cross(r[:-1], r[1:]), normal)
    cos_part = np.einsum("ij,ij->i", r[:-1], r[1:])
    step = np.arctan2(sin_part, cos_part)  # (-π, π]
    if t_unix is None:
        step = np.where(step < -0.5 * np.pi, step + TWO_PI, step)
    else:
        t = _times(t_unix)
        if t.shape != (n,):
            raise ValueError(f"t_unix must have shape ({n},), got {t.shape}")
        period = orbital_period_s(r, v)
        mean_motion = 0.5 * (TWO_PI / period[:-1] + TWO_PI / period[1:])
        expected = mean_motion * np.diff(t)
        step = step + TWO_PI * np.round((expected - step) / TWO_PI)
    phase[1:] = np.cumsum(step)
    return phase


# --------------------------------------------------------------------------- orbit design


def sun_synchronous_inclination_deg(altitude_km: float, eccentricity: float = 0.0) -> float:
    """Inclination, deg, whose secular J2 nodal drift is 360 deg per tropical year.

    dΩ/dt = −(3/2) J2 (R/p)² n cos i, the secular J2 nodal regression (Vallado 2013, ch. 9;
    Wertz & Larson, SMAD, sun-synchronous orbits), with a = R_eq + altitude_km, p = a(1 − e²),
    n = √(μ/a³); J2 and R of WGS-72 (the SGP4 constants), μ = MU_EARTH_KM3_S2. SGP4 itself
    (J2², J4 terms, Brouwer mean motion) then drifts within 0.1 % of the target rate.
    """
    if not 0.0 <= eccentricity < 1.0:
        raise ValueError(f"eccentricity must be in [0, 1), got {eccentricity}")
    a_km = R_EARTH_EQUATORIAL_KM + float(altitude_km)
    if a_km * (1.0 - eccentricity) <= R_EARTH_EQUATORIAL_KM:
        raise ValueError(f"perigee below the surface (altitude {altitude_km} km, e {eccentricity})")
    p_km = a_km * (1.0 - eccentricity**2)
    n_rad_s = math.sqrt(MU_EARTH_KM3_S2 / a_km**3)
    node_rate = TWO_PI / (_TROPICAL_YEAR_DAYS * SECONDS_PER_DAY)
    cos_i = -node_rate / (1.5 * wgs72.j2 * (wgs72.radiusearthkm / p_km) ** 2 * n_rad_s)
    if cos_i < -1.0:
        raise ValueError(
            f"no sun-synchronous orbit at {altitude_km} km: J2 drift too weak (max ~5,900 km)"
        )
    return math.degrees(math.acos(cos_i))


def raan_for_ltan_deg(epoch_unix: float, ltan_hours: float) -> float:
    """RAAN, deg in [0, 360), that puts the ascending node at local time ``ltan_hours``.

    RAAN = α_sun + 15°/h · (LTAN − 12 h), α_sun the apparent Sun's right ascension in TEME at
    ``epoch_unix`` (:func:`calib_core.sun.sun_right_ascension_rad`): apparent solar time.
    """
    if not 0.0 <= ltan_hours < 24.0:
        raise ValueError(f"ltan_hours must be in [0, 24), got {ltan_hours}")
    ra_deg = float(sun_right_ascension_rad(epoch_unix)[0]) / DEG_TO_RAD
    return (ra_deg + 15.0 * (ltan_hours - 12.0)) % 360.0


def _tle_epoch(epoch_unix: float) -> str:
    """YYDDD.DDDDDDDD (day of year from 1.0 at 1 January 0 h UTC)."""
    d = _dt.datetime.fromtimestamp(epoch_unix, tz=_dt.UTC)
    if not 1957 <= d.year <= 2056:
        raise ValueError(f"TLE epochs must lie in 1957-2056, got {d.year}")
    start = _dt.datetime(d.year, 1, 1, tzinfo=_dt.UTC).timestamp()
    day = (epoch_unix - start) / SECONDS_PER_DAY + 1.0
    return f"{d.year % 100:02d}{day:012.8f}"


def _tle_exponent(value: float) -> str:
    """Eight-character TLE field ±MMMMM±E meaning ±0.MMMMM × 10^±E (BSTAR, n-dot-dot)."""
    if value == 0.0:
        return " 00000-0"
    exponent = math.floor(math.log10(abs(value))) + 1
    mantissa = round(abs(value) / 10.0**exponent * 1e5)
    if mantissa >= 100000:
        mantissa //= 10
        exponent += 1
    if not -9 <= exponent <= 9:
        raise ValueError(f"{value} cannot be written in a TLE exponent field")
    sign = "-" if value < 0 else " "
    return f"{sign}{mantissa:05d}{'-' if exponent < 0 else '+'}{abs(exponent)}"


def _angle(value_deg: float) -> str:
    a = round(value_deg % 360.0, 4)
    return f"{0.0 if a >= 360.0 else a:8.4f}"


def _tle_lines(
    *,
    norad_id: int,
    epoch: str,
    bstar: float,
    inclination_deg: float,
    raan_deg: float,
    eccentricity: float,
    arg_perigee_deg: float,
    mean_anomaly_deg: float,
    mean_motion_rev_day: float,
) -> tuple[str, str]:
    ecc = round(eccentricity * 1e7)
    l1 = (
        f"1 {norad_id:05d}U {'':8s} {epoch} {' .00000000'} {' 00000-0'} "
        f"{_tle_exponent(bstar)} 0  999"
    )
    l2 = (
        f"2 {norad_id:05d} {inclination_deg:8.4f} {_angle(raan_deg)} {ecc:07d} "
        f"{_angle(arg_perigee_deg)} {_angle(mean_anomaly_deg)} {mean_motion_rev_day:11.8f}"
        f"{0:5d}"
    )
    return l1 + str(tle_checksum(l1)), l2 + str(tle_checksum(l2))


def _mean_radius_km(satrec: Satrec, samples: int = 720) -> float:
    """Time-averaged |r| over one Kozai period from the epoch (SGP4 mean altitude + R_eq)."""
    period_days = TWO_PI / float(satrec.no_kozai) / 1440.0
    fr = satrec.jdsatepochF + np.arange(samples) * (period_days / samples)
    err, r, _ = satrec.sgp4_array(np.full(samples, satrec.jdsatepoch), fr)
    if np.any(np.asarray(err) != 0):
        raise ValueError("SGP4 cannot propagate this orbit (decayed or out of range)")
    return float(np.mean(np.linalg.norm(r, axis=1)))


def make_tle(
    *,
    epoch_unix: float,
    altitude_km: float,
    inclination_deg: float,
    raan_deg: float,
    eccentricity: float = 0.0,
    arg_perigee_deg: float = 0.0,
    mean_anomaly_deg: float = 0.0,
    norad_id: int = 99999,
    bstar: float = 0.0,
    name: str | None = None,
) -> Tle:
    """A TLE (parsed by :func:`calib_core.tle.parse_tle`) for a designed orbit.

    ``altitude_km`` is the SGP4 *mean* altitude a − R_eq (R_eq = 6378.137 km), where a is
    realised as the time-averaged geocentric distance over one orbit divided by (1 + e²/2).
    The TLE mean motion is a Kozai mean motion, and SGP4's short-period terms shift the
    average radius by several km from the Kepler value; the mean motion is therefore adjusted
    by propagating one orbit with SGP4 until the average radius matches (to < 1 m). The epoch
    is rounded to the TLE's 1e-8 day (0.86 ms): use the returned ``epoch_unix``.
    """
    if not 0.0 <= eccentricity < 1.0:
        raise ValueError(f"eccentricity must be in [0, 1), got {eccentricity}")
    if not 0.0 <= inclination_deg <= 180.0:
        raise ValueError(f"inclination_deg must be in [0, 180], got {inclination_deg}")
    if not 1 <= norad_id <= 99999:
        raise ValueError(f"norad_id must be in 1..99999, got {norad_id}")
    a_km = R_EARTH_EQUATORIAL_KM + float(altitude_km)
    if a_km * (1.0 - eccentricity) <= R_EARTH_EQUATORIAL_KM + 80.0:
        raise ValueError(
            f"perigee below 80 km (altitude {altitude_km} km, eccentricity {eccentricity})"
        )
    target_km = a_km * (1.0 + 0.5 * eccentricity**2)
    rev_day = math.sqrt(MU_EARTH_KM3_S2 / a_km**3) * SECONDS_PER_DAY / TWO_PI
    epoch = _tle_epoch(float(epoch_unix))
    mean_r = math.nan
    for _ in range(10):
        l1, l2 = _tle_lines(
            norad_id=norad_id,
            epoch=epoch,
            bstar=bstar,
            inclination_deg=inclination_deg,
            raan_deg=raan_deg,
            eccentricity=eccentricity,
            arg_perigee_deg=arg_perigee_deg,
            mean_anomaly_deg=mean_anomaly_deg,
            mean_motion_rev_day=rev_day,
        )
        tle = parse_tle(l1, l2, name)
        mean_r = _mean_radius_km(tle.satrec)
        if abs(mean_r - target_km) < 1e-3:
            return tle
        rev_day *= (mean_r / target_km) ** 1.5
        if not 0.0 < rev_day < 100.0:
            raise ValueError(f"altitude {altitude_km} km cannot be written as a TLE")
    raise ValueError(
        f"no TLE mean motion gives a mean altitude of {altitude_km} km "
        f"(last try {mean_r - R_EARTH_EQUATORIAL_KM:.3f} km)"
    )
