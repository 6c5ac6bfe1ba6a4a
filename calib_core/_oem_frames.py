"""Time scales and reference frames of CCSDS OEM ephemerides, converted to what calib_core uses
(Unix seconds UTC, TEME), with ``erfa`` (pyerfa, the IAU SOFA library).

Frames (r, v in km, km/s; UT1 = UTC and polar motion ignored, as in :mod:`calib_core.frames`):

- ``TEME``: as given.
- ``ITRF``: r_TEME = R3(−θ) r_ITRF and v_TEME = R3(−θ) (v_ITRF + ω × r_ITRF), θ the IAU-82 GMST
  of :func:`calib_core.frames.gmst_rad` and ω = OMEGA_EARTH_RAD_S: exactly the inverse of the
  TEME → ECEF rotation calib_core uses for the IGRF, so an ITRF ephemeris gives the same
  Earth-fixed positions it was written with.
- ``GCRF``: TEME is the pseudo-Earth-fixed frame rotated back by GMST (Vallado et al. 2006,
  AIAA 2006-6753, "Revisiting Spacetrack Report #3", sec. on TEME), so
  r_TEME = R3(ERA − θ) C r_GCRF, with C the IAU 2006/2000A GCRS → CIRS matrix (``erfa.c2i06a``,
  TT) and ERA the Earth rotation angle (``erfa.era00``). The velocity is rotated by the same
  matrix (its rate, ~1e-11 rad/s from precession, changes v by < 1e-7 km/s).
- ``EME2000``: first rotated to GCRF by the frame bias (``erfa.bp06``, 23 mas at most).

Accuracy: TEME as SGP4 defines it rests on the IAU-76/80 precession-nutation; the IAU 2006/2000A
pole used here departs from it by tens of mas, i.e. ~1-3 m in LEO (the classical route
R3(−Eq_eq) N80 P76 gives the same to that level; tests/core/test_oem.py checks both). UT1 = UTC
mostly cancels in ERA − θ (both rotate with the Earth): < 1 mm per second of UT1 − UTC.
"""

from __future__ import annotations

import erfa
import numpy as np

from ._arrays import FloatArray
from .constants import OMEGA_EARTH_RAD_S, SECONDS_PER_DAY
from .frames import gmst_rad
from .timeutil import unix_to_jd

#: frames an OEM may use here
OEM_FRAMES = ("EME2000", "GCRF", "TEME", "ITRF")
#: time systems an OEM may use here, and their offset from TAI (s): scale = TAI + offset
TIME_OFFSETS_FROM_TAI_S = {"TAI": 0.0, "TT": 32.184, "GPS": -19.0}
OEM_TIME_SYSTEMS = ("UTC", *TIME_OFFSETS_FROM_TAI_S)


def _tai_minus_utc_s(t_utc_unix: FloatArray) -> FloatArray:
    """TAI − UTC (leap seconds, ``erfa.dat``) at UTC Unix times (from 1972 on)."""
    days = np.floor(t_utc_unix / SECONDS_PER_DAY)
    d64 = days.astype("int64").astype("datetime64[D]")
    y = d64.astype("datetime64[Y]")
    m = d64.astype("datetime64[M]")
    year = y.astype(np.int64) + 1970
    month = (m - y.astype("datetime64[M]")).astype(np.int64) + 1
    day = (d64 - m.astype("datetime64[D]")).astype(np.int64) + 1
    frac = t_utc_unix / SECONDS_PER_DAY - days
    return np.asarray(erfa.dat(year, month, day, frac), dtype=np.float64)


def to_utc_unix(t_scale: FloatArray, time_system: str) -> FloatArray:
    """Unix-like seconds read in ``time_system`` (UTC, TAI, TT, GPS) as Unix seconds UTC.

    For TAI, TT and GPS the leap seconds are taken at the UTC date (``erfa.dat``), iterated
    once so that times next to a leap second use the right count.
    """
    if time_system == "UTC":
        return t_scale
    tai = t_scale - TIME_OFFSETS_FROM_TAI_S[time_system]
    utc = tai - _tai_minus_utc_s(tai - 37.0)
    out: FloatArray = tai - _tai_minus_utc_s(utc)
    return out


def from_utc_unix(t_utc_unix: FloatArray, time_system: str) -> FloatArray:
    """The inverse of :func:`to_utc_unix`."""
    if time_system == "UTC":
        return t_utc_unix
    out: FloatArray = (
        t_utc_unix + _tai_minus_utc_s(t_utc_unix) + TIME_OFFSETS_FROM_TAI_S[time_system]
    )
    return out


def _rz(angle_rad: FloatArray) -> FloatArray:
    """R3(angle) per element (N, 3, 3): the frame rotation v' = R3 v about z."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    out = np.zeros((angle_rad.size, 3, 3))
    out[:, 0, 0] = c
    out[:, 0, 1] = s
    out[:, 1, 0] = -s
    out[:, 1, 1] = c
    out[:, 2, 2] = 1.0
    return out


def gcrf_to_teme_rows(t_utc_unix: FloatArray) -> FloatArray:
    """(N, 3, 3) matrices M with r_TEME = M r_GCRF (module docstring)."""
    jd, fr = unix_to_jd(t_utc_unix)
    tai1, tai2 = erfa.utctai(jd, fr)
    tt1, tt2 = erfa.taitt(tai1, tai2)
    c = np.asarray(erfa.c2i06a(tt1, tt2), dtype=np.float64)
    era = np.asarray(erfa.era00(jd, fr), dtype=np.float64)
    rows: FloatArray = np.einsum("nij,njk->nik", _rz(era - gmst_rad(t_utc_unix)), c)
    return rows


def eme2000_to_gcrf_rows(t_utc_unix: FloatArray) -> FloatArray:
    """The frame bias B^T (3, 3) with r_GCRF = B^T r_EME2000 (``erfa.bp06``; constant)."""
    jd, fr = unix_to_jd(t_utc_unix[:1] if t_utc_unix.size else np.array([0.0]))
    rb, _, _ = erfa.bp06(jd, fr)
    return np.ascontiguousarray(np.asarray(rb, dtype=np.float64)[0].T)


def itrf_to_teme(
    t_utc_unix: FloatArray, r_km: FloatArray, v_km_s: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """ITRF (polar motion ignored) to TEME, velocity with the ω × r term."""
    rows_t = np.transpose(_rz(gmst_rad(t_utc_unix)), (0, 2, 1))  # R3(−θ)
    omega = np.array([0.0, 0.0, OMEGA_EARTH_RAD_S])
    v_inertial = v_km_s + np.cross(omega, r_km)
    r = np.einsum("nij,nj->ni", rows_t, r_km)
    v = np.einsum("nij,nj->ni", rows_t, v_inertial)
    return r, v


def teme_to_itrf(
    t_utc_unix: FloatArray, r_km: FloatArray, v_km_s: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The inverse of :func:`itrf_to_teme`."""
    rows = _rz(gmst_rad(t_utc_unix))
    r = np.einsum("nij,nj->ni", rows, r_km)
    omega = np.array([0.0, 0.0, OMEGA_EARTH_RAD_S])
    v = np.einsum("nij,nj->ni", rows, v_km_s) - np.cross(omega, r)
    return r, v


def to_teme(
    frame: str, t_utc_unix: FloatArray, r_km: FloatArray, v_km_s: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """States in ``frame`` (one of OEM_FRAMES) at UTC Unix times, as TEME states."""
    if frame == "TEME":
        return r_km, v_km_s
    if frame == "ITRF":
        return itrf_to_teme(t_utc_unix, r_km, v_km_s)
    rows = gcrf_to_teme_rows(t_utc_unix)
    if frame == "EME2000":
        rows = np.einsum("nij,jk->nik", rows, eme2000_to_gcrf_rows(t_utc_unix))
    r = np.einsum("nij,nj->ni", rows, r_km)
    v = np.einsum("nij,nj->ni", rows, v_km_s)
    return r, v


def from_teme(
    frame: str, t_utc_unix: FloatArray, r_km: FloatArray, v_km_s: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """TEME states as states in ``frame`` (the inverse of :func:`to_teme`)."""
    if frame == "TEME":
        return r_km, v_km_s
    if frame == "ITRF":
        return teme_to_itrf(t_utc_unix, r_km, v_km_s)
    rows = gcrf_to_teme_rows(t_utc_unix)
    if frame == "EME2000":
        rows = np.einsum("nij,jk->nik", rows, eme2000_to_gcrf_rows(t_utc_unix))
    r = np.einsum("nji,nj->ni", rows, r_km)
    v = np.einsum("nji,nj->ni", rows, v_km_s)
    return r, v


__all__ = [
    "OEM_FRAMES",
    "OEM_TIME_SYSTEMS",
    "from_teme",
    "from_utc_unix",
    "to_teme",
    "to_utc_unix",
]
