"""Solar ephemeris against IAU 2006/2000A (pyerfa) and a published value.

The reference is the *apparent* direction (light-time and annual aberration included),
because sun_unit_teme gives the direction sunlight arrives from, which is what a Sun-pointed
array or a Sun sensor sees; geometric and apparent differ by about 20.5" (0.0057 deg), more than
half the 0.01 deg requirement, so the choice matters and is checked below.
"""

from __future__ import annotations

import warnings

import erfa
import numpy as np
import pytest

from calib_core import iso_to_unix
from calib_core.constants import AU_KM
from calib_core.sun import sun_position_teme_km, sun_right_ascension_rad, sun_unit_teme

REQUIREMENT_DEG = 0.01  # the specified accuracy
DOCUMENTED_DEG = 0.001  # what the module documents (a few arcsec)
T_1990 = iso_to_unix("1990-01-01T00:00:00Z")
T_2050 = iso_to_unix("2050-12-31T00:00:00Z")


def _tt_jd(t_unix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """UTC Unix seconds -> TT two-part JD with erfa's leap-second table."""
    days = np.floor(t_unix / 86400.0)
    utc1, utc2 = 2440587.5 + days, (t_unix - days * 86400.0) / 86400.0
    with warnings.catch_warnings():
        # beyond the table erfa warns "dubious year" and keeps the last TAI-UTC (37 s)
        warnings.simplefilter("ignore", erfa.ErfaWarning)
        tai1, tai2 = erfa.utctai(utc1, utc2)
    return erfa.taitt(tai1, tai2)


def _erfa_sun_teme(t_unix: np.ndarray, apparent: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Reference unit vector (N, 3) in TEME and distance (N,) in AU, from pyerfa."""
    tt1, tt2 = _tt_jd(t_unix)
    pvh, pvb = erfa.epv00(tt1, tt2)  # Earth heliocentric / barycentric, BCRS axes, AU, AU/d
    earth_b, earth_vb = pvb["p"], pvb["v"]
    sun_b = earth_b - pvh["p"]
    dist = np.linalg.norm(pvh["p"], axis=1)
    if apparent:
        sun_vb = earth_vb - pvh["v"]
        light_days = dist / erfa.DC
        p = sun_b - sun_vb * light_days[:, None] - earth_b  # Sun at emission time
        p /= np.linalg.norm(p, axis=1, keepdims=True)
        beta = earth_vb / erfa.DC
        p = erfa.ab(p, beta, dist, np.sqrt(1.0 - np.sum(beta * beta, axis=1)))
    else:
        p = -pvh["p"] / dist[:, None]
    tod = np.einsum("nij,nj->ni", erfa.pnm06a(tt1, tt2), p)  # true equator and equinox of date
    ee = erfa.eqeq94(tt1, tt2)  # TOD -> TEME: R3(equation of the equinoxes)
    c, s = np.cos(ee), np.sin(ee)
    teme = np.stack([c * tod[:, 0] + s * tod[:, 1], -s * tod[:, 0] + c * tod[:, 1], tod[:, 2]], 1)
    return teme, dist


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def test_direction_matches_erfa_apparent_1990_2050() -> None:
    t = np.linspace(T_1990, T_2050, 4001) + 1234.5  # every ~5.6 days, all times of day
    ref, _ = _erfa_sun_teme(t)
    err = _angle_deg(sun_unit_teme(t), ref)
    assert np.max(err) < DOCUMENTED_DEG < REQUIREMENT_DEG
    # the test can tell apparent from geometric: ours is ~20" from the geometric direction
    geometric, _ = _erfa_sun_teme(t, apparent=False)
    assert np.min(_angle_deg(sun_unit_teme(t), geometric)) > 0.004


def test_distance_matches_erfa() -> None:
    t = np.linspace(T_1990, T_2050, 1001)
    _, dist_au = _erfa_sun_teme(t)
    r = np.linalg.norm(sun_position_teme_km(t), axis=1)
    assert np.max(np.abs(r / AU_KM - dist_au)) < 1e-5  # AU (1,500 km)


def test_meeus_example_25b_published_value() -> None:
    # Meeus (1998), Astronomical Algorithms, ex. 25.b / p. 165 (full VSOP87): 1992 October 13.0 TD
    # apparent RA 13h13m30.749s, Dec -7d47'01.74" (true equator and equinox of date).
    tt_jd = 2448908.5
    t_unix = (tt_jd - 2440587.5) * 86400.0 - 59.184  # TT - UTC in October 1992: 32.184 + 27 s
    ee = erfa.eqeq94(tt_jd, 0.0)
    x, y, z = sun_unit_teme(t_unix)[0]
    tod = np.array([np.cos(ee) * x - np.sin(ee) * y, np.sin(ee) * x + np.cos(ee) * y, z])
    ra = np.radians((13 + 13 / 60 + 30.749 / 3600) * 15.0)
    dec = -np.radians(7 + 47 / 60 + 1.74 / 3600)
    published = np.array([np.cos(dec) * np.cos(ra), np.cos(dec) * np.sin(ra), np.sin(dec)])
    assert _angle_deg(tod, published) < DOCUMENTED_DEG


def test_right_ascension_consistent_with_unit_vector() -> None:
    t = np.linspace(T_1990, T_2050, 777)
    s = sun_unit_teme(t)
    ra = sun_right_ascension_rad(t)
    assert np.all((ra >= 0.0) & (ra < 2 * np.pi))
    assert np.max(np.abs(np.angle(np.exp(1j * (ra - np.arctan2(s[:, 1], s[:, 0])))))) < 1e-14
    # published March equinox of 2026, 14:46 UTC: apparent RA 0 (0.02 deg = 29 min of motion)
    eq = iso_to_unix("2026-03-20T14:46:00Z")
    assert abs(np.degrees(np.angle(np.exp(1j * sun_right_ascension_rad(eq)[0])))) < 0.02


def test_dense_requests_match_single_evaluations() -> None:
    # large requests are evaluated on a grid and interpolated; compare with one-by-one values
    t = iso_to_unix("2026-06-21T00:00:00Z") + np.arange(100_000) * 1.7
    dense = sun_unit_teme(t)
    picks = np.arange(0, t.size, 997)
    single = np.concatenate([sun_unit_teme(t[i]) for i in picks])
    assert np.max(_angle_deg(dense[picks], single)) < 1e-6  # deg
    assert np.allclose(np.linalg.norm(dense, axis=1), 1.0, atol=1e-15)


@pytest.mark.parametrize("n", [1, 1000])
def test_output_shapes(n: int) -> None:
    t = np.linspace(T_1990, T_2050, n)
    assert sun_unit_teme(t).shape == (n, 3)
    assert sun_position_teme_km(t).shape == (n, 3)
    assert sun_right_ascension_rad(t).shape == (n,)
    assert sun_unit_teme(float(t[0])).shape == (1, 3)
