"""Frames and rotations against pyerfa, scipy, published values and invariants."""

from __future__ import annotations

import erfa
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib_core import iso_to_unix
from calib_core.frames import (
    ecef_to_spherical,
    ecef_to_teme,
    gmst_rad,
    lvlh_components,
    lvlh_rows,
    matTvec,
    matvec,
    quat_components_body_to_eci,
    quat_to_rows_body_to_eci,
    rows_to_quat_wxyz,
    small_rotation_rows,
    spherical_to_ecef_vectors,
    sun_pointing_rows,
    teme_to_ecef,
    teme_to_ecef_rows,
)
from calib_core.timeutil import unix_to_jd

MU_KM3_S2 = 398600.8
ROT_TOL = 1e-12  # orthonormality / determinant tolerance (dimensionless)
T_1990 = iso_to_unix("1990-01-01T00:00:00Z")
T_2050 = iso_to_unix("2050-12-31T00:00:00Z")


def _states(n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Random bound LEO-to-HEO states (r km, v km/s), prograde and retrograde."""
    rng = np.random.default_rng(seed)
    r = rng.normal(size=(n, 3))
    r *= rng.uniform(6600.0, 40000.0, size=(n, 1)) / np.linalg.norm(r, axis=1, keepdims=True)
    v = rng.normal(size=(n, 3))
    v *= (
        np.sqrt(MU_KM3_S2 / np.linalg.norm(r, axis=1, keepdims=True))
        * rng.uniform(0.8, 1.3, size=(n, 1))
        / np.linalg.norm(v, axis=1, keepdims=True)
    )
    return r, v


def _assert_rotations(m: np.ndarray) -> None:
    eye = np.einsum("nij,nkj->nik", m, m)
    assert np.max(np.abs(eye - np.eye(3))) < ROT_TOL
    assert np.max(np.abs(np.linalg.det(m) - 1.0)) < ROT_TOL


def _angle_rad(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


# --------------------------------------------------------------------------- GMST, TEME/ECEF


def test_gmst_matches_erfa_gmst82() -> None:
    t = np.linspace(T_1990, T_2050, 5001) + 0.123
    jd, fr = unix_to_jd(t)
    diff = np.angle(np.exp(1j * (gmst_rad(t) - erfa.gmst82(jd, fr))))
    assert np.max(np.abs(diff)) < 1e-11  # rad (0.002 mas)
    assert np.all((gmst_rad(t) >= 0.0) & (gmst_rad(t) < 2 * np.pi))


def test_gmst_vallado_example_3_5() -> None:
    # Vallado (2013) Example 3-5: 20 August 1992, 12:14 UT1 -> GMST = 152.578787810 deg
    t = iso_to_unix("1992-08-20T12:14:00Z")
    assert np.degrees(gmst_rad(t)) == pytest.approx(152.578787810, abs=1e-6)


def test_gmst_sofa_test_value() -> None:
    # SOFA t_sofa_c.c, t_gmst82: iauGmst82(2400000.5, 53736.0) = 1.754174981860675096 rad
    t = (2400000.5 + 53736.0 - 2440587.5) * 86400.0
    assert float(gmst_rad(t)) == pytest.approx(1.754174981860675096, abs=1e-11)


def test_teme_ecef_round_trip_and_invariance() -> None:
    rng = np.random.default_rng(3)
    t = rng.uniform(T_1990, T_2050, 1000)
    v = rng.normal(size=(1000, 3)) * 7000.0
    e = teme_to_ecef(v, t)
    assert np.max(np.abs(ecef_to_teme(e, t) - v)) < 1e-9  # km
    assert np.max(np.abs(np.linalg.norm(e, axis=1) - np.linalg.norm(v, axis=1))) < 1e-9
    assert np.allclose(e[:, 2], v[:, 2], rtol=0, atol=1e-12)
    _assert_rotations(teme_to_ecef_rows(t))


def test_teme_to_ecef_is_rotation_by_gmst() -> None:
    # the TEME x axis seen from ECEF lies at longitude -GMST on the equator
    t = np.linspace(T_1990, T_2050, 97)
    e = teme_to_ecef(np.array([1.0, 0.0, 0.0]), t)
    lon = np.arctan2(e[:, 1], e[:, 0])
    assert np.max(np.abs(np.angle(np.exp(1j * (lon + gmst_rad(t)))))) < 1e-12


def test_single_time_broadcasts_over_vectors() -> None:
    v = np.random.default_rng(4).normal(size=(50, 3))
    t0 = T_1990 + 12345.6
    one = teme_to_ecef(v, t0)
    many = teme_to_ecef(v, np.full(50, t0))
    assert one.shape == (50, 3)
    assert np.array_equal(one, many)
    assert ecef_to_teme(v[0], np.full(7, t0)).shape == (7, 3)
    with pytest.raises(ValueError, match="times"):
        teme_to_ecef(v, np.full(3, t0))


# --------------------------------------------------------------------------- orbit frames


def test_lvlh_definition_on_constructed_geometry() -> None:
    r = np.array([[7000.0, 0.0, 0.0]])
    v = np.array([[0.0, 7.5, 0.0]])
    m = lvlh_rows(r, v)[0]
    assert np.allclose(m, [[0, 1, 0], [0, 0, -1], [-1, 0, 0]], atol=1e-15)
    # body z (nadir) sees the Earth's centre: M @ (-r) is +z
    assert np.allclose(matvec(m, -r[0]) / 7000.0, [0, 0, 1], atol=1e-15)


def test_lvlh_frames_orthonormal_and_x_within_flight_path_angle() -> None:
    r, v = _states(1000)
    m = lvlh_rows(r, v)
    _assert_rotations(m)
    x, y, z = m[:, 0], m[:, 1], m[:, 2]
    assert np.allclose(z, -r / np.linalg.norm(r, axis=1, keepdims=True), atol=1e-14)
    h = np.cross(r, v)
    assert np.allclose(y, -h / np.linalg.norm(h, axis=1, keepdims=True), atol=1e-14)
    vhat = v / np.linalg.norm(v, axis=1, keepdims=True)
    flight_path = np.arcsin(np.sum(r * vhat, axis=1) / np.linalg.norm(r, axis=1))
    assert np.max(np.abs(_angle_rad(x, vhat) - np.abs(flight_path))) < 1e-9  # rad
    assert np.all(np.sum(x * v, axis=1) > 0.0)  # along-track, not against it


def test_sun_pointing_definition_on_constructed_geometry() -> None:
    r = np.array([7000.0, 0.0, 0.0])
    v = np.array([0.0, 7.5, 0.0])  # orbit normal +Z
    s = np.array([0.0, 1.0, 0.0])
    m = sun_pointing_rows(r, v, s)[0]
    assert np.allclose(m, [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-15)
    assert np.allclose(matvec(m, s), [0, 0, -1], atol=1e-15)  # body -z towards the Sun


def test_sun_pointing_frames_random_and_degenerate() -> None:
    r, v = _states(1000, seed=5)
    rng = np.random.default_rng(6)
    s = rng.normal(size=(1000, 3))
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    n = np.cross(r, v)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    s[:3] = n[:3]  # Sun exactly along the orbit normal: x undefined, fallback axis
    s[3] = -n[3]
    m = sun_pointing_rows(r, v, s)
    assert np.all(np.isfinite(m))
    _assert_rotations(m)
    assert np.allclose(m[:, 2], -s, atol=1e-14)
    assert np.max(np.abs(np.sum(m[4:, 0] * n[4:], axis=1))) < 1e-12  # x is normal to n
    # one Sun vector broadcast over all states
    assert sun_pointing_rows(r, v, s[10]).shape == (1000, 3, 3)


# --------------------------------------------------------------------------- attitude


def test_quaternion_to_matrix_matches_scipy() -> None:
    rng = np.random.default_rng(7)
    q = rng.normal(size=(1000, 4))  # both signs of w; not normalised
    R = quat_to_rows_body_to_eci(q)
    qn = q / np.linalg.norm(q, axis=1, keepdims=True)
    ref = Rotation.from_quat(qn[:, [1, 2, 3, 0]]).as_matrix()
    assert np.max(np.abs(R - ref)) < 1e-14
    _assert_rotations(R)
    body = rng.normal(size=(1000, 3))
    assert np.allclose(matvec(R, body), Rotation.from_quat(qn[:, [1, 2, 3, 0]]).apply(body))


def test_matrix_to_quaternion_matches_scipy_all_pivots() -> None:
    rng = np.random.default_rng(8)
    rots = Rotation.random(1000, random_state=9)
    # near-180-degree rotations about each axis exercise the x, y and z pivots
    axes = np.eye(3)[rng.integers(0, 3, 30)] + 1e-3 * rng.normal(size=(30, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    near_pi = Rotation.from_rotvec(axes * (np.pi - 1e-6))
    R = np.concatenate([rots.as_matrix(), near_pi.as_matrix(), np.eye(3)[np.newaxis]])
    q = rows_to_quat_wxyz(R)
    assert np.all(q[:, 0] >= 0.0)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    ref = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    assert np.max(np.abs(np.abs(np.sum(q * ref, axis=1)) - 1.0)) < 1e-12
    assert np.max(np.abs(quat_to_rows_body_to_eci(q) - R)) < 1e-12


def test_small_rotation_matches_scipy_rotvec() -> None:
    rng = np.random.default_rng(10)
    phi = np.concatenate(
        [
            rng.normal(size=(500, 3)) * 3.5e-4,  # 0.02 deg jitter
            rng.normal(size=(497, 3)),  # large angles
            np.zeros((1, 3)),
            np.array([[1e-12, -2e-12, 0.0], [1e-5, 0.0, 0.0]]),
        ]
    )
    m = small_rotation_rows(phi)
    assert np.max(np.abs(m - Rotation.from_rotvec(phi).as_matrix())) < 1e-14
    _assert_rotations(m)
    assert np.array_equal(small_rotation_rows(np.zeros(3))[0], np.eye(3))


# --------------------------------------------------------------------------- spherical


def test_spherical_round_trip_against_independent_unit_vectors() -> None:
    rng = np.random.default_rng(11)
    r = rng.normal(size=(1000, 3)) * 7000.0
    r_km, colat, lon = ecef_to_spherical(r)
    back = r_km[:, None] * np.stack(
        [np.sin(colat) * np.cos(lon), np.sin(colat) * np.sin(lon), np.cos(colat)], axis=1
    )
    assert np.max(np.abs(back - r)) < 1e-9  # km
    # e_r, e_phi = z x r / |z x r|, e_theta = e_phi x e_r  (south): built without angles
    e_r = r / r_km[:, None]
    e_phi = np.cross([0.0, 0.0, 1.0], r)
    e_phi /= np.linalg.norm(e_phi, axis=1, keepdims=True)
    e_theta = np.cross(e_phi, e_r)
    b = rng.normal(size=(1000, 3)) * 3e4
    comps = [np.sum(b * e, axis=1) for e in (e_r, e_theta, e_phi)]
    assert np.max(np.abs(spherical_to_ecef_vectors(*comps, colat, lon) - b)) < 1e-8  # nT


def test_spherical_at_the_poles() -> None:
    r = np.array([[0.0, 0.0, 7000.0], [0.0, 0.0, -6900.0]])
    r_km, colat, lon = ecef_to_spherical(r)
    assert np.array_equal(r_km, [7000.0, 6900.0])
    assert np.array_equal(colat, [0.0, np.pi])
    assert np.all(np.isfinite(lon))
    # north pole, longitude 30 deg: south (theta) points along that meridian, away from +z
    lon30 = np.radians(30.0)
    out = spherical_to_ecef_vectors([1.0, 0.0], [0.0, 1.0], [0.0, 0.0], [0.0, 0.0], lon30)
    assert np.all(np.isfinite(out))
    assert np.allclose(out, [[0, 0, 1], [np.cos(lon30), np.sin(lon30), 0]], atol=1e-15)
    south = spherical_to_ecef_vectors(2.0, 0.0, 0.0, np.pi, 0.0)
    assert np.allclose(south, [[0, 0, -2.0]], atol=1e-15)


# --------------------------------------------------------------------------- helpers, shapes


def test_matvec_and_transpose() -> None:
    rng = np.random.default_rng(12)
    m = rng.normal(size=(20, 3, 3))
    v = rng.normal(size=(20, 3))
    assert np.allclose(matvec(m, v), (m @ v[:, :, None])[:, :, 0], rtol=0, atol=1e-14)
    assert np.allclose(matTvec(m, v), (np.swapaxes(m, 1, 2) @ v[:, :, None])[:, :, 0], atol=1e-14)
    assert matvec(m[0], v).shape == (20, 3)


@pytest.mark.parametrize("n", [1, 1000])
def test_output_shapes(n: int) -> None:
    r, v = _states(n, seed=13)
    t = np.linspace(T_1990, T_2050, n)
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    assert gmst_rad(t).shape == (n,)
    assert teme_to_ecef_rows(t).shape == (n, 3, 3)
    assert teme_to_ecef(r, t).shape == (n, 3)
    assert ecef_to_teme(r, t).shape == (n, 3)
    assert lvlh_rows(r, v).shape == (n, 3, 3)
    assert sun_pointing_rows(r, v, r[::-1]).shape == (n, 3, 3)
    assert quat_to_rows_body_to_eci(q).shape == (n, 3, 3)
    assert rows_to_quat_wxyz(lvlh_rows(r, v)).shape == (n, 4)
    assert small_rotation_rows(r * 1e-8).shape == (n, 3, 3)
    assert all(a.shape == (n,) for a in ecef_to_spherical(r))
    assert spherical_to_ecef_vectors(t, t, t, t, t).shape == (n, 3)


def test_channel_major_frames_equal_the_per_sample_matrices() -> None:
    """lvlh_components / quat_components_body_to_eci (component rows) against lvlh_rows /
    quat_to_rows_body_to_eci (per-sample 3x3), to round-off, orbit and attitude at random."""
    rng = np.random.default_rng(7)
    r = rng.normal(size=(500, 3)) * 7000.0
    v = rng.normal(size=(500, 3)) * 7.5
    q = rng.normal(size=(500, 4)) * 3.0  # not normalised: both normalise
    F = lvlh_components(np.ascontiguousarray(r.T), np.ascontiguousarray(v.T))
    R = quat_components_body_to_eci(np.ascontiguousarray(q.T))
    assert F.shape == R.shape == (3, 3, 500)
    np.testing.assert_allclose(np.moveaxis(F, -1, 0), lvlh_rows(r, v), rtol=0, atol=1e-14)
    np.testing.assert_allclose(
        np.moveaxis(R, -1, 0), quat_to_rows_body_to_eci(q), rtol=0, atol=1e-14
    )
