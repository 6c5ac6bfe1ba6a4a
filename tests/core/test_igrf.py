"""IGRF-14 synthesis: against ppigrf, the IAGA reference program, the poles and invariants."""

from __future__ import annotations

import datetime as dt
import math
import os
from pathlib import Path

import numpy as np
import pytest

from calib_core import igrf, igrf_ecef, igrf_spherical, igrf_teme, iso_to_unix, set_igrf_threads
from calib_core.frames import ecef_to_teme, teme_to_ecef
from calib_core.timeutil import decimal_year

# Two exact syntheses of the same coefficients at the same epoch differ by rounding only
# (observed ~1e-10 nT); the requirement is 0.1 nT.
SAME_MODEL_TOL_NT = 1e-6
A_KM = 6371.2


def _unix_of_decimal_year(year: float) -> float:
    """Unix seconds of a calendar-exact decimal year (the convention of decimal_year)."""
    whole = math.floor(year)
    start = dt.datetime(whole, 1, 1, tzinfo=dt.UTC).timestamp()
    end = dt.datetime(whole + 1, 1, 1, tzinfo=dt.UTC).timestamp()
    return start + (year - whole) * (end - start)


def _ppigrf_epochs(t_unix: np.ndarray) -> list[dt.datetime]:
    """Instants at which ppigrf's coefficients equal ours at t_unix.

    ppigrf interpolates linearly in elapsed time between the 5-year epochs (pandas 'time'
    interpolation), we linearly in calendar-exact decimal year; the two differ by up to
    ~0.05 nT. The instant with the same fraction of its 5-year interval removes the difference.
    """
    years = decimal_year(t_unix)
    out = []
    for y in years:
        y0 = 5.0 * math.floor(y / 5.0)
        frac = (y - y0) / 5.0
        t0 = dt.datetime(int(y0), 1, 1)
        t1 = dt.datetime(int(y0) + 5, 1, 1)
        out.append(t0 + frac * (t1 - t0))
    return out


def _ppigrf(r_km, colat_rad, lon_rad, dates):  # type: ignore[no-untyped-def]
    """ppigrf.igrf_gc at per-point dates (it evaluates every date at every point)."""
    ppigrf = pytest.importorskip("ppigrf")
    with np.errstate(divide="ignore", invalid="ignore"):  # its B_phi is 0/0 on the pole
        br, bt, bp = ppigrf.igrf_gc(r_km, np.degrees(colat_rad), np.degrees(lon_rad), dates)
    return np.diagonal(br), np.diagonal(bt), np.diagonal(bp)


def _random_points(n: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    r = A_KM + rng.uniform(0.0, 2000.0, n)
    colat = np.arccos(rng.uniform(-1.0, 1.0, n))
    lon = rng.uniform(-np.pi, np.pi, n)
    t = rng.uniform(iso_to_unix("1990-01-01T00:00:00Z"), iso_to_unix("2029-12-31T00:00:00Z"), n)
    return r, colat, lon, t


def test_matches_ppigrf_on_random_points_and_dates() -> None:
    r, colat, lon, t = _random_points(300, seed=11)
    ours = igrf_spherical(r, colat, lon, t)
    ref = _ppigrf(r, colat, lon, _ppigrf_epochs(t))
    for a, b in zip(ours, ref, strict=True):
        assert np.max(np.abs(a - b)) < SAME_MODEL_TOL_NT
    assert np.max(np.abs(ours[0])) > 10_000.0  # a real field was compared


# Output of the IAGA reference synthesis program igrf14syn (geocentric input: decimal year,
# r km, colatitude deg, east longitude deg -> X north, Y east, Z down, nT), as distributed
# in the test data of JuliaSpace/SatelliteToolboxGeomagneticField.jl
# (test/IGRF14_test_geocentric.txt). Values printed to 1e-5 nT; the program's own rounding
# leaves differences of up to ~0.01 nT.
IGRF14SYN_GEOCENTRIC = [
    (1900.0, 6610.46, 68.00, 165.11, 27405.59329, 3074.66838, 17132.54518),
    (1949.3, 6738.43, 89.92, 55.30, 28321.59739, -1639.20107, -9689.29713),
    (1985.1, 7386.16, 0.05, 0.32, 664.68242, -1268.46751, 37518.62935),
    (1991.7, 7895.51, 34.52, 186.99, 9961.03296, 1855.53539, 25360.82131),
    (1998.1, 6927.09, 72.19, 227.43, 22323.16980, 4239.86857, 17748.99078),
    (2012.2, 6455.32, 4.81, 190.69, 716.25521, 404.85533, 54898.32179),
    (2022.1, 7207.24, 46.47, 114.85, 17343.43338, -1717.75319, 33139.75721),
    (2027.9, 6518.00, 45.06, 138.29, 23401.96250, -4296.86589, 42525.97951),
]
IGRF14SYN_TOL_NT = 0.02


def test_matches_iaga_reference_program() -> None:
    table = np.array(IGRF14SYN_GEOCENTRIC)
    t = np.array([_unix_of_decimal_year(y) for y in table[:, 0]])
    br, bt, bp = igrf_spherical(table[:, 1], np.radians(table[:, 2]), np.radians(table[:, 3]), t)
    np.testing.assert_allclose(-bt, table[:, 4], rtol=0, atol=IGRF14SYN_TOL_NT)
    np.testing.assert_allclose(bp, table[:, 5], rtol=0, atol=IGRF14SYN_TOL_NT)
    np.testing.assert_allclose(-br, table[:, 6], rtol=0, atol=IGRF14SYN_TOL_NT)


def test_coefficient_file_epochs_and_secular_variation() -> None:
    model = igrf._model()
    np.testing.assert_array_equal(model.epochs_yr, np.arange(1900.0, 2030.1, 5.0))
    # The last column is 2025 + 5 SV. IGRF-14 SV 2025-2030 (nT/yr), published with the model:
    # g10 12.6, g11 10.0, h11 -21.5.
    g = model.gauss_nT
    keys = igrf.GAUSS
    for key, sv in (((1, 0, 0), 12.6), ((1, 1, 0), 10.0), ((1, 1, 1), -21.5)):
        j = keys.index(key)
        assert (g[-1, j] - g[-2, j]) / 5.0 == pytest.approx(sv, abs=1e-9)
    assert g[-2, keys.index((1, 0, 0))] == -29350.0  # g10 of IGRF 2025


def test_field_is_linear_in_time_between_epochs() -> None:
    r, colat, lon, _ = _random_points(50, seed=3)
    t0, t1, tm = (_unix_of_decimal_year(y) for y in (2020.0, 2025.0, 2022.5))
    b0, b1, bm = (np.array(igrf_spherical(r, colat, lon, t)) for t in (t0, t1, tm))
    np.testing.assert_allclose(bm, 0.5 * (b0 + b1), rtol=0, atol=1e-8)
    assert np.max(np.abs(b1 - b0)) > 10.0  # the field does change over the interval


def test_poles_are_finite_and_continuous() -> None:
    n_lon = 7
    lon = np.linspace(-np.pi, np.pi, n_lon, endpoint=False) + 0.1
    r = np.linspace(6356.8, 8400.0, n_lon)
    t = np.linspace(iso_to_unix("1995-03-01T00:00:00Z"), iso_to_unix("2029-06-01T00:00:00Z"), n_lon)
    for pole, sign in ((0.0, 1.0), (np.pi, -1.0)):
        for eps in (0.0, 1e-12, 1e-9):
            on = np.array(igrf_spherical(r, np.full(n_lon, pole + sign * eps), lon, t))
            assert np.all(np.isfinite(on))
        exact = np.array(igrf_spherical(r, np.full(n_lon, pole), lon, t))
        near = np.array(igrf_spherical(r, np.full(n_lon, pole + sign * 1e-9), lon, t))
        # |dB/dθ| < 1e5 nT/rad, so 1e-9 rad moves the field by < 1e-4 nT
        np.testing.assert_allclose(exact, near, rtol=0, atol=1e-3)
        # ppigrf is finite 1e-9 rad off the pole (P_n^m / sin θ is well behaved there)
        ref_near = _ppigrf(r, np.full(n_lon, pole + sign * 1e-9), lon, _ppigrf_epochs(t))
        np.testing.assert_allclose(near, np.array(ref_near), rtol=0, atol=SAME_MODEL_TOL_NT)
        # on the pole ppigrf's B_r and B_θ are still finite (its B_φ is 0/0)
        ref_on = _ppigrf(r, np.full(n_lon, pole), lon, _ppigrf_epochs(t))
        np.testing.assert_allclose(exact[:2], np.array(ref_on[:2]), rtol=0, atol=SAME_MODEL_TOL_NT)


def test_pole_components_rotate_with_the_meridian() -> None:
    # On the axis the vector is one; (B_θ, B_φ) are its components on the meridian's south and
    # east directions, which turn with the longitude.
    t = iso_to_unix("2026-03-20T00:00:00Z")
    lon = np.linspace(0.0, 2.0 * np.pi, 9)
    for colat, z_km in ((0.0, 7000.0), (np.pi, -7000.0)):
        b_r, b_t, b_p = igrf_spherical(7000.0, colat, lon, t)
        b = igrf_ecef([0.0, 0.0, z_km], t)
        ct = np.cos(colat)
        np.testing.assert_allclose(b_r, b[2] * ct, rtol=0, atol=1e-6)
        np.testing.assert_allclose(b_t, ct * (b[0] * np.cos(lon) + b[1] * np.sin(lon)), atol=1e-6)
        np.testing.assert_allclose(b_p, -b[0] * np.sin(lon) + b[1] * np.cos(lon), atol=1e-6)
        assert np.hypot(b[0], b[1]) > 100.0  # the polar field has a horizontal part to rotate


def _ecef_points(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    r, colat, lon, t = _random_points(n, seed)
    xyz = np.stack(
        [r * np.sin(colat) * np.cos(lon), r * np.sin(colat) * np.sin(lon), r * np.cos(colat)],
        axis=1,
    )
    return xyz, t


def test_ecef_equals_spherical_rotated() -> None:
    r, colat, lon, t = _random_points(200, seed=5)
    xyz, _ = _ecef_points(200, seed=5)
    b = igrf_ecef(xyz, t)
    st, ct, sp, cp = np.sin(colat), np.cos(colat), np.sin(lon), np.cos(lon)
    br, bt, bp = igrf_spherical(r, colat, lon, t)
    expect = np.stack(
        [
            br * st * cp + bt * ct * cp - bp * sp,
            br * st * sp + bt * ct * sp + bp * cp,
            br * ct - bt * st,
        ],
        axis=1,
    )
    np.testing.assert_allclose(b, expect, rtol=0, atol=1e-7)


def test_teme_agrees_with_ecef_after_rotation() -> None:
    r_teme, t = _ecef_points(500, seed=7)
    b_teme = igrf_teme(r_teme, t)
    b_via_ecef = ecef_to_teme(igrf_ecef(teme_to_ecef(r_teme, t), t), t)
    np.testing.assert_allclose(b_teme, b_via_ecef, rtol=0, atol=1e-7)
    # a rotation about z changes neither |B|, nor B_z, nor the radial component
    b_ecef = igrf_ecef(teme_to_ecef(r_teme, t), t)
    np.testing.assert_allclose(
        np.linalg.norm(b_teme, axis=1), np.linalg.norm(b_ecef, axis=1), rtol=0, atol=1e-7
    )
    np.testing.assert_allclose(b_teme[:, 2], b_ecef[:, 2], rtol=0, atol=1e-7)
    # and the frames differ: the rotation was applied
    assert np.max(np.abs(b_teme[:, :2] - b_ecef[:, :2])) > 100.0


def test_shapes_and_scalar_time() -> None:
    t = iso_to_unix("2026-03-20T00:00:00Z")
    xyz, _ = _ecef_points(1000, seed=2)
    assert igrf_ecef(xyz, t).shape == (1000, 3)
    assert igrf_teme(xyz, t).shape == (1000, 3)
    assert igrf_ecef(xyz[0], t).shape == (3,)
    assert igrf_ecef(xyz[:1], t).shape == (1, 3)
    np.testing.assert_array_equal(igrf_ecef(xyz[0], t), igrf_ecef(xyz[:1], [t])[0])
    # one scalar time == the same time for every point
    np.testing.assert_allclose(igrf_ecef(xyz, t), igrf_ecef(xyz, np.full(1000, t)), atol=1e-9)
    b = igrf_spherical(7000.0, 1.0, 2.0, t)
    assert all(np.shape(c) == () for c in b)
    grid = igrf_spherical(7000.0, np.linspace(0, np.pi, 5)[:, None], np.linspace(0, 6, 4), t)
    assert all(c.shape == (5, 4) for c in grid)
    np.testing.assert_allclose(grid[0][1, 2], igrf_spherical(7000.0, np.pi / 4, 4.0, t)[0])
    assert igrf_ecef(np.zeros((0, 3)), t).shape == (0, 3)
    with pytest.raises(ValueError, match="one time or one per point"):
        igrf_ecef(xyz, np.full(7, t))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        igrf_ecef(np.zeros((4, 2)), t)


def test_chunked_parallel_run_equals_small_batches() -> None:
    # Enough points for several chunks on the thread pool, times shuffled over 8 model
    # intervals (the points are sorted by interval internally and restored).
    n = 4 * igrf._CHUNK + 123
    xyz, t = _ecef_points(n, seed=9)
    whole = igrf_ecef(xyz, t)
    parts = np.concatenate([igrf_ecef(xyz[i : i + 97], t[i : i + 97]) for i in range(0, n, 97)])
    np.testing.assert_allclose(whole, parts, rtol=0, atol=1e-8)


def test_years_since_epoch_is_calendar_exact() -> None:
    model = igrf._model()
    rng = np.random.default_rng(4)
    t = rng.uniform(model.epochs_unix[0], model.epochs_unix[-1], 2000)
    k = np.minimum(np.searchsorted(model.epochs_unix, t, side="right") - 1, 25)
    tau = igrf._years_since_epoch(model, t, k)
    np.testing.assert_allclose(tau, decimal_year(t) - model.epochs_yr[k], rtol=0, atol=1e-12)


def test_dates_outside_the_model_raise() -> None:
    xyz = np.array([[7000.0, 0.0, 0.0]])
    start, end = iso_to_unix("1900-01-01T00:00:00Z"), iso_to_unix("2030-01-01T00:00:00Z")
    assert np.all(np.isfinite(igrf_ecef(xyz, start)))
    assert np.all(np.isfinite(igrf_ecef(xyz, end)))
    for bad in (start - 1.0, end + 1.0):
        with pytest.raises(ValueError, match=r"1900\.0 to 2030\.0"):
            igrf_ecef(xyz, bad)
    with pytest.raises(ValueError, match=r"1900\.0 to 2030\.0"):
        igrf_spherical([7000.0, 7000.0], 1.0, 0.0, [end - 10.0, end + 3600.0])
    with pytest.raises(ValueError, match=r"span 3\d\d\d\."):
        igrf_ecef(xyz, 5e10)  # far beyond the datetime64[ns] range of decimal_year
    with pytest.raises(ValueError, match="finite"):
        igrf_teme(xyz, float("nan"))
    with pytest.raises(ValueError, match="centre"):
        igrf_ecef(np.zeros(3), end)


_THREADS_PROBE = """
import threading, numpy as np
from calib_core import igrf_teme, set_igrf_threads
n = {n}
if n:
    set_igrf_threads(n)
rng = np.random.default_rng(3)
u = rng.normal(size=(50_000, 3))
r = 6371.2 * 1.1 * u / np.linalg.norm(u, axis=1)[:, None]
t = 1.7e9 + rng.uniform(0, 86400, 50_000)
b = igrf_teme(r, t)
np.save({out!r}, b)
print(sum(th.name.startswith("igrf") for th in threading.enumerate()))
"""


def test_igrf_threads_can_be_limited_to_the_calling_thread(tmp_path: Path) -> None:
    """With ``set_igrf_threads(1)`` (what a job worker sets) a large synthesis starts no
    thread and gives the field of the default, multi-threaded run (rounding only)."""
    import subprocess
    import sys

    counts = {}
    for n in (0, 1):
        out = tmp_path / f"b{n}.npy"
        run = subprocess.run(
            [sys.executable, "-c", _THREADS_PROBE.format(n=n, out=str(out))],
            capture_output=True,
            text=True,
            check=True,
        )
        counts[n] = int(run.stdout.strip())
    assert counts[1] == 0
    if (os.cpu_count() or 1) > 1:
        assert counts[0] >= 2  # the default spreads the chunks over the cores
    default, single = np.load(tmp_path / "b0.npy"), np.load(tmp_path / "b1.npy")
    assert np.abs(single - default).max() <= SAME_MODEL_TOL_NT
    with pytest.raises(ValueError):
        set_igrf_threads(0)
