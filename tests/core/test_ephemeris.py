"""Ephemeris against Vallado's SGP4 verification set, raw SGP4, Kepler truth and orbit design."""

from __future__ import annotations

import math
from importlib import resources

import numpy as np
import pytest

import calib_core.ephemeris as ephemeris
from calib_core import (
    Tle,
    iso_to_unix,
    make_tle,
    parse_tle,
    propagate,
    raan_for_ltan_deg,
    sun_synchronous_inclination_deg,
)
from calib_core.constants import MU_EARTH_KM3_S2, R_EARTH_EQUATORIAL_KM
from calib_core.ephemeris import orbit_phase_rad, orbital_period_s
from calib_core.sun import sun_right_ascension_rad
from calib_core.timeutil import unix_to_jd

POS_TOL_KM = 1e-3  # 1 m
VEL_TOL_KM_S = 1e-6  # 1 mm/s
SSO_RATE_DEG_DAY = 360.0 / 365.2421897  # one revolution per tropical year
EPOCH = iso_to_unix("2026-03-20T00:00:00Z")

# verification cases: near-Earth (eccentric, drag, circular) and deep-space (Molniya, GEO, HEO)
VERIFICATION_IDS = (5, 6251, 28057, 8195, 14128, 21897, 20413)


def _verification_set() -> tuple[dict[int, Tle], dict[int, np.ndarray]]:
    """Vallado's SGP4-VER.TLE and tcppver.out as shipped with the sgp4 package."""
    pkg = resources.files("sgp4")
    lines = [
        ln for ln in pkg.joinpath("SGP4-VER.TLE").read_text().splitlines() if ln[:2] in ("1 ", "2 ")
    ]
    tles: dict[int, Tle] = {}
    for l1, l2 in zip(lines[::2], lines[1::2], strict=True):
        sat = int(l1[2:7])
        if sat in VERIFICATION_IDS and sat not in tles:
            tles[sat] = parse_tle(l1[:69], l2[:69])
    rows: dict[int, list[list[float]]] = {}
    current: int | None = None
    for ln in pkg.joinpath("tcppver.out").read_text().splitlines():
        if ln.rstrip().endswith("xx"):
            sat = int(ln.split()[0])
            current = sat if sat in VERIFICATION_IDS and sat not in rows else None
            if current is not None:
                rows[current] = []
        elif current is not None and ln.strip():
            rows[current].append([float(x) for x in ln.split()[:7]])
    return tles, {k: np.array(v) for k, v in rows.items()}


def _epoch_unix(tle: Tle) -> float:
    """Element epoch without the rounding of adding the two Julian-date parts first."""
    return (tle.satrec.jdsatepoch - 2440587.5) * 86400.0 + tle.satrec.jdsatepochF * 86400.0


def _raw(tle: Tle, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    err, r, v = tle.satrec.sgp4_array(*unix_to_jd(t))
    return r, v, err == 0


def _sso(**kw: float) -> Tle:
    alt = float(kw.pop("altitude_km", 685.0))
    return make_tle(
        epoch_unix=EPOCH,
        altitude_km=alt,
        inclination_deg=sun_synchronous_inclination_deg(alt),
        raan_deg=float(kw.pop("raan_deg", 100.0)),
        **kw,  # type: ignore[arg-type]
    )


@pytest.fixture
def node_counter(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Sizes of the SGP4 calls made inside propagate (grid nodes or raw samples)."""
    sizes: list[int] = []
    real = ephemeris._sgp4

    def spy(satrec, t):  # type: ignore[no-untyped-def]
        sizes.append(int(t.size))
        return real(satrec, t)

    monkeypatch.setattr(ephemeris, "_sgp4", spy)
    return sizes


# --------------------------------------------------------------------------- SGP4 verification


@pytest.mark.parametrize("sat", VERIFICATION_IDS)
def test_published_verification_values(sat: int) -> None:
    tles, expected = _verification_set()
    rows = expected[sat]
    t = _epoch_unix(tles[sat]) + rows[:, 0] * 60.0
    r, v, ok = propagate([tles[sat]], t)
    assert ok.all()
    assert np.max(np.linalg.norm(r - rows[:, 1:4], axis=1)) < POS_TOL_KM
    assert np.max(np.linalg.norm(v - rows[:, 4:7], axis=1)) < VEL_TOL_KM_S


@pytest.mark.parametrize("sat", VERIFICATION_IDS)
def test_published_values_through_the_interpolation_grid(sat: int, node_counter: list[int]) -> None:
    # the published times embedded in a dense request, so that the grid path is taken
    tles, expected = _verification_set()
    rows = expected[sat]
    t_pub = _epoch_unix(tles[sat]) + rows[:, 0] * 60.0
    dense = np.arange(t_pub.min(), t_pub.max(), 2.5)
    t = np.concatenate([dense, t_pub])
    r, v, ok = propagate([tles[sat]], t)
    assert max(node_counter) < t.size / 2  # interpolated, not propagated sample by sample
    pub = slice(dense.size, None)
    assert ok.all()
    assert np.max(np.linalg.norm(r[pub] - rows[:, 1:4], axis=1)) < POS_TOL_KM
    assert np.max(np.linalg.norm(v[pub] - rows[:, 4:7], axis=1)) < VEL_TOL_KM_S


# 14128 and 20413: SGP4 itself jumps (deep-space Lyddane switch) by 1.7 km at 2069.5 min and
# by 1,700 km at 1843.1 min; those intervals must be propagated directly, not interpolated.
@pytest.mark.parametrize("sat", [28057, 8195, 21897, 14128, 20413])
def test_interpolation_error_against_raw_sgp4(sat: int, node_counter: list[int]) -> None:
    tles, _ = _verification_set()
    t = _epoch_unix(tles[sat]) + np.arange(0.0, 2 * 86400.0, 1.0) + 0.37
    r, v, ok = propagate([tles[sat]], t)
    assert max(node_counter) < t.size / 2
    r0, v0, ok0 = _raw(tles[sat], t)
    assert np.array_equal(ok, ok0)
    assert np.max(np.linalg.norm(r - r0, axis=1)) < POS_TOL_KM
    assert np.max(np.linalg.norm(v - v0, axis=1)) < VEL_TOL_KM_S


def test_interpolation_error_leo_day_at_10_hz() -> None:
    tle = _sso()
    t = tle.epoch_unix + np.arange(864_000) * 0.1
    r, v, ok = propagate([tle], t)
    r0, v0, _ = _raw(tle, t)
    assert ok.all()
    assert np.max(np.linalg.norm(r - r0, axis=1)) < POS_TOL_KM
    assert np.max(np.linalg.norm(v - v0, axis=1)) < VEL_TOL_KM_S


def test_sgp4_errors_become_mask_and_nan() -> None:
    # 22312 (SL-6 R/B) decays about 4.5 h after its epoch (tcppver.out stops there)
    lines = resources.files("sgp4").joinpath("SGP4-VER.TLE").read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("1 22312"))
    tle = parse_tle(lines[i][:69], lines[i + 1][:69])
    for step in (60.0, 1.0):  # sparse (direct) and dense (grid)
        t = _epoch_unix(tle) + np.arange(0.0, 86400.0 / 4.0 * 1.5, step)
        r, v, ok = propagate([tle], t)
        r0, v0, ok0 = _raw(tle, t)
        assert ok[0] and not ok[-1]
        assert np.array_equal(ok, ok0)  # exactly SGP4's verdict, also next to the decay
        assert np.all(np.isnan(r[~ok])) and np.all(np.isnan(v[~ok]))
        assert np.max(np.linalg.norm(r[ok] - r0[ok], axis=1)) < POS_TOL_KM
        assert np.max(np.linalg.norm(v[ok] - v0[ok], axis=1)) < VEL_TOL_KM_S


def test_nearest_epoch_selection() -> None:
    # three element sets of one satellite with visibly different planes, listed out of order
    epochs = [EPOCH + 2 * 86400.0, EPOCH, EPOCH + 5 * 86400.0]
    tles = [
        make_tle(epoch_unix=e, altitude_km=700.0, inclination_deg=98.0, raan_deg=raan)
        for e, raan in zip(epochs, (40.0, 10.0, 70.0), strict=True)
    ]
    ep = np.array([t.epoch_unix for t in tles])
    rng = np.random.default_rng(1)
    sparse = rng.uniform(EPOCH - 86400.0, EPOCH + 7 * 86400.0, 500)  # unsorted
    dense = np.arange(EPOCH - 86400.0, EPOCH + 7 * 86400.0, 2.0)  # sorted, grid path
    by_epoch = np.argsort(ep)
    for t in (sparse, dense, dense[::-1]):
        # nearest epoch; at an exact tie (dense hits EPOCH + 1 d) the earlier one, as documented
        nearest = by_epoch[np.argmin(np.abs(t[:, None] - ep[by_epoch][None, :]), axis=1)]
        r, v, ok = propagate(tles, t)
        assert ok.all()
        raw = [_raw(tle, t) for tle in tles]
        want_r = np.choose(nearest[:, None], [x[0] for x in raw])
        want_v = np.choose(nearest[:, None], [x[1] for x in raw])
        assert np.max(np.linalg.norm(r - want_r, axis=1)) < POS_TOL_KM
        assert np.max(np.linalg.norm(v - want_v, axis=1)) < VEL_TOL_KM_S
        for k in range(3):  # and the others are far away: the choice is visible
            other = nearest != k
            assert np.min(np.linalg.norm(r[other] - raw[k][0][other], axis=1)) > 10.0


# --------------------------------------------------------------------------- orbit geometry


def _kepler(a_km: float, e: float, inc_deg: float, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Two-body truth: r, v (TEME-like axes) and the continuous true anomaly since t[0]."""
    n = math.sqrt(MU_EARTH_KM3_S2 / a_km**3)
    m = n * (t - t[0]) + 0.3
    ecc_anom = m.copy()
    for _ in range(30):
        ecc_anom -= (ecc_anom - e * np.sin(ecc_anom) - m) / (1.0 - e * np.cos(ecc_anom))
    beta = e / (1.0 + math.sqrt(1.0 - e * e))
    nu = ecc_anom + 2.0 * np.arctan(beta * np.sin(ecc_anom) / (1.0 - beta * np.cos(ecc_anom)))
    p = a_km * (1.0 - e * e)
    r_mag = p / (1.0 + e * np.cos(nu))
    pf_r = np.stack([r_mag * np.cos(nu), r_mag * np.sin(nu), 0 * nu], axis=1)
    k = math.sqrt(MU_EARTH_KM3_S2 / p)
    pf_v = np.stack([-k * np.sin(nu), k * (e + np.cos(nu)), 0 * nu], axis=1)
    i, raan, argp = math.radians(inc_deg), 0.7, 1.1
    rot = (
        _rz(raan)
        @ np.array([[1, 0, 0], [0, math.cos(i), -math.sin(i)], [0, math.sin(i), math.cos(i)]])
        @ _rz(argp)
    )
    return pf_r @ rot.T, pf_v @ rot.T, nu - nu[0], 2 * math.pi / n


def _rz(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def test_orbital_period_vis_viva() -> None:
    a = np.array([6778.0, 7063.0, 26560.0, 42164.0])
    e = np.array([0.0, 0.01, 0.7, 0.0])
    r_p = a * (1 - e)
    v_p = np.sqrt(MU_EARTH_KM3_S2 * (1 + e) / r_p)  # perigee speed
    r = np.stack([r_p, 0 * a, 0 * a], axis=1)
    v = np.stack([0 * a, v_p, 0 * a], axis=1)
    want = 2 * np.pi * np.sqrt(a**3 / MU_EARTH_KM3_S2)
    assert np.allclose(orbital_period_s(r, v), want, rtol=1e-12)
    escape = np.sqrt(2 * MU_EARTH_KM3_S2 / 7000.0) * 1.01
    assert np.isnan(orbital_period_s([7000.0, 0, 0], [0, escape, 0])[0])


@pytest.mark.parametrize(("e", "inc_deg"), [(0.0, 98.0), (0.001, 51.6), (0.3, 120.0)])
def test_orbit_phase_matches_kepler_truth(e: float, inc_deg: float) -> None:
    t = EPOCH + np.arange(0.0, 4 * 86400.0, 10.0)
    r, v, truth, period = _kepler(7000.0 / (1 - e), e, inc_deg, t)
    phase = orbit_phase_rad(r, v)
    assert np.max(np.abs(phase - truth)) < 1e-9  # rad
    assert np.all(np.diff(phase) > 0)
    # gaps shorter than half an orbit, without times
    keep = np.ones(t.size, dtype=bool)
    for start in range(2000, t.size - 1000, 3000):
        keep[start : start + int(0.45 * period / 10.0)] = False
    assert np.max(np.abs(orbit_phase_rad(r[keep], v[keep]) - truth[keep])) < 1e-9
    # a gap of 5.3 orbits needs the times
    keep = np.ones(t.size, dtype=bool)
    keep[1000 : 1000 + int(5.3 * period / 10.0)] = False
    with_t = orbit_phase_rad(r[keep], v[keep], t[keep])
    assert np.max(np.abs(with_t - truth[keep])) < 1e-9
    assert np.max(np.abs(orbit_phase_rad(r[keep], v[keep]) - truth[keep])) > 6.0  # 2π missing


def test_orbit_phase_on_sgp4_orbit() -> None:
    tle = _sso()
    t = tle.epoch_unix + np.arange(0.0, 86400.0, 10.0)
    r, v, _ = propagate([tle], t)
    phase = orbit_phase_rad(r, v, t)
    assert np.all(np.diff(phase) > 0)
    # orbits per day between the osculating Kepler count and the TLE mean motion (± 0.1 %)
    orbits = phase[-1] / (2 * np.pi) * 86400.0 / (t[-1] - t[0])
    assert orbits == pytest.approx(tle.satrec.no_kozai * 1440.0 / (2 * np.pi), rel=1e-3)


# --------------------------------------------------------------------------- orbit design


def test_make_tle_round_trip() -> None:
    tle = make_tle(
        epoch_unix=EPOCH + 12345.678,
        altitude_km=650.0,
        inclination_deg=97.9876,
        raan_deg=-20.0,
        eccentricity=0.0012,
        arg_perigee_deg=90.0,
        mean_anomaly_deg=359.99999,
        norad_id=43210,
        bstar=3.8792e-5,
        name="TESTSAT",
    )
    again = parse_tle(tle.line1, tle.line2, tle.name)
    assert (again.line1, again.line2, again.name) == (tle.line1, tle.line2, "TESTSAT")
    assert len(tle.line1) == len(tle.line2) == 69
    assert tle.norad_id == 43210
    assert tle.epoch_unix == pytest.approx(EPOCH + 12345.678, abs=1e-3)  # s
    sat = tle.satrec
    assert math.degrees(sat.inclo) == pytest.approx(97.9876, abs=1e-9)
    assert math.degrees(sat.nodeo) == pytest.approx(340.0, abs=1e-9)
    assert math.degrees(sat.argpo) == pytest.approx(90.0, abs=1e-9)
    assert math.degrees(sat.mo) == pytest.approx(0.0, abs=1e-9)  # 359.99999 rounds to 360 = 0
    assert sat.ecco == pytest.approx(0.0012, abs=1e-12)
    assert sat.bstar == pytest.approx(3.8792e-5, rel=1e-12)
    neg = make_tle(
        epoch_unix=EPOCH, altitude_km=500, inclination_deg=51.6, raan_deg=0, bstar=-1.3525e-4
    )
    assert neg.satrec.bstar == pytest.approx(-1.3525e-4, rel=1e-12)


@pytest.mark.parametrize(
    ("altitude_km", "inc_deg", "e"), [(685.0, 98.13, 0.0), (400.0, 51.6, 0.0), (1200.0, 30.0, 0.01)]
)
def test_make_tle_mean_altitude(altitude_km: float, inc_deg: float, e: float) -> None:
    tle = make_tle(
        epoch_unix=EPOCH,
        altitude_km=altitude_km,
        inclination_deg=inc_deg,
        raan_deg=50.0,
        eccentricity=e,
    )
    period = tle.period_s
    one_orbit = tle.epoch_unix + np.arange(720) * (period / 720)
    day = tle.epoch_unix + np.arange(0.0, 86400.0, 5.0)
    for t, tol_km in ((one_orbit, 1e-3), (day, 2.0)):
        r, _, ok = propagate([tle], t)
        assert ok.all()
        mean_alt = np.mean(np.linalg.norm(r, axis=1)) / (1 + 0.5 * e * e) - R_EARTH_EQUATORIAL_KM
        assert abs(mean_alt - altitude_km) < tol_km


@pytest.mark.parametrize("altitude_km", [500.0, 685.0, 800.0])
def test_sun_synchronous_raan_drift_over_30_days(altitude_km: float) -> None:
    tle = _sso(altitude_km=altitude_km)
    t = tle.epoch_unix + np.arange(0.0, 30 * 86400.0, 60.0)
    r, v, ok = propagate([tle], t)
    assert ok.all()
    h = np.cross(r, v)
    raan_deg = np.degrees(np.unwrap(np.arctan2(h[:, 0], -h[:, 1])))
    rate = np.polyfit((t - t[0]) / 86400.0, raan_deg, 1)[0]
    assert rate == pytest.approx(SSO_RATE_DEG_DAY, rel=0.01)  # spec: 5 %


def test_sun_synchronous_inclination_limits() -> None:
    assert 97.0 < sun_synchronous_inclination_deg(400.0) < sun_synchronous_inclination_deg(900.0)
    assert sun_synchronous_inclination_deg(700.0, 0.01) > 90.0
    with pytest.raises(ValueError, match="sun-synchronous"):
        sun_synchronous_inclination_deg(7000.0)


@pytest.mark.parametrize("ltan_hours", [6.0, 10.5, 13.75, 22.0])
def test_raan_for_ltan_puts_the_node_at_that_local_time(ltan_hours: float) -> None:
    raan = raan_for_ltan_deg(EPOCH, ltan_hours)
    tle = _sso(raan_deg=raan, mean_anomaly_deg=300.0)
    t = tle.epoch_unix + np.arange(0.0, 7000.0, 0.5)
    r, _, _ = propagate([tle], t)
    j = np.flatnonzero((r[:-1, 2] < 0) & (r[1:, 2] >= 0))[0]  # first ascending node
    f = -r[j, 2] / (r[j + 1, 2] - r[j, 2])
    node = r[j] + f * (r[j + 1] - r[j])
    t_node = t[j] + f * 0.5
    hour_angle = np.arctan2(node[1], node[0]) - sun_right_ascension_rad(t_node)[0]
    local_time = (12.0 + np.degrees(np.angle(np.exp(1j * hour_angle))) / 15.0) % 24.0
    assert local_time == pytest.approx(ltan_hours, abs=0.01)  # h (36 s)


def test_make_tle_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="perigee"):
        make_tle(epoch_unix=EPOCH, altitude_km=50.0, inclination_deg=98.0, raan_deg=0.0)
    with pytest.raises(ValueError, match="norad_id"):
        make_tle(epoch_unix=EPOCH, altitude_km=700, inclination_deg=98, raan_deg=0, norad_id=100000)
    with pytest.raises(ValueError, match="1957-2056"):
        make_tle(
            epoch_unix=iso_to_unix("2060-01-01T00:00:00Z"),
            altitude_km=700,
            inclination_deg=98,
            raan_deg=0,
        )


# --------------------------------------------------------------------------- shapes


@pytest.mark.parametrize("n", [1, 1000])
def test_output_shapes(n: int) -> None:
    tle = _sso()
    t = tle.epoch_unix + np.linspace(0.0, 86400.0, n)
    r, v, ok = propagate([tle], t)
    assert r.shape == (n, 3) and v.shape == (n, 3) and ok.shape == (n,) and ok.dtype == bool
    assert orbital_period_s(r, v).shape == (n,)
    assert orbit_phase_rad(r, v).shape == (n,)
    assert orbit_phase_rad(r, v, t).shape == (n,)
    r1, _, _ = propagate([tle], float(t[0]))
    assert r1.shape == (1, 3)
    assert propagate([tle], np.empty(0))[0].shape == (0, 3)
