"""The simulator: its output obeys its own measurement model and the stated geometry."""

from __future__ import annotations

import numpy as np
import pytest

from calib_core import SimulationSpec, igrf_teme, schedule_for, simulate, true_bias_at
from calib_core.frames import lvlh_rows, quat_to_rows_body_to_eci, sun_pointing_rows
from calib_core.sun import sun_unit_teme
from tests.helpers.sim_cases import START, scenario


def test_measurement_model_and_truth_consistency() -> None:
    sim = scenario("ep_day")
    tm = sim.telemetry
    clean = ~tm.mtq  # type: ignore[operator]
    resid = tm.b_nT[clean] - sim.field_true_nT[clean] - sim.bias_true_nT[clean]
    # 10 nT white noise (values rounded to 1 pT)
    assert np.std(resid) == pytest.approx(10.0, rel=0.05)
    assert abs(np.mean(resid)) < 0.5
    # torquer-flagged samples carry large disturbances
    dist = np.linalg.norm(
        tm.b_nT[~clean] - sim.field_true_nT[~clean] - sim.bias_true_nT[~clean], axis=1
    )
    assert np.all(dist > 1000.0)
    assert 0.005 < np.mean(~clean) < 0.015


def test_attitude_matches_nominal_mode_definitions() -> None:
    sim = scenario("mixed_long")
    tm = sim.telemetry
    R = quat_to_rows_body_to_eci(tm.quat_wxyz)  # body -> ECI
    rows_true = np.transpose(R, (0, 2, 1))
    assert tm.r_km is not None and tm.v_km_s is not None
    ep = tm.mode == "earth"
    sp = tm.mode == "sun"
    nominal_ep = lvlh_rows(tm.r_km[ep], tm.v_km_s[ep])
    nominal_sp = sun_pointing_rows(tm.r_km[sp], tm.v_km_s[sp], sun_unit_teme(tm.time_unix[sp]))
    # jitter 0.02 deg 1-sigma per axis: every axis within 0.2 deg of nominal
    for got, want in ((rows_true[ep], nominal_ep), (rows_true[sp], nominal_sp)):
        cosang = np.einsum("nij,nij->ni", got, want)
        assert np.degrees(np.arccos(np.clip(cosang, -1, 1))).max() < 0.2
    # EP body z is nadir, SP body -z is the Sun
    zb = rows_true[:, 2, :]
    rhat = tm.r_km / np.linalg.norm(tm.r_km, axis=1, keepdims=True)
    assert np.all(np.einsum("ni,ni->n", zb[ep], -rhat[ep]) > np.cos(np.radians(0.2)))
    s = sun_unit_teme(tm.time_unix[sp])
    assert np.all(np.einsum("ni,ni->n", -zb[sp], s) > np.cos(np.radians(0.2)))


def test_field_magnitude_is_igrf_plus_small_external() -> None:
    sim = scenario("ep_day")
    tm = sim.telemetry
    assert tm.r_km is not None
    b_igrf = igrf_teme(tm.r_km, tm.time_unix)
    # rotations preserve |B|: the IGRF part in the magnetometer frame has the ECI magnitude
    np.testing.assert_allclose(
        np.linalg.norm(sim.field_igrf_nT, axis=1), np.linalg.norm(b_igrf, axis=1), rtol=1e-12
    )
    ext = np.linalg.norm(sim.field_true_nT - sim.field_igrf_nT, axis=1)
    assert 15.0 < np.median(ext) < 45.0  # the 25 nT unmodelled external field
    # a 685 km orbit sees roughly 18,000-50,000 nT
    mag = np.linalg.norm(b_igrf, axis=1)
    assert mag.min() > 15_000 and mag.max() < 55_000


def test_bias_profiles() -> None:
    sim = scenario("ep_drift")
    t_end = float(sim.telemetry.time_unix[-1])
    days = (t_end - START) / 86400.0  # last sample of [start, start + 48 h)
    np.testing.assert_allclose(
        true_bias_at(sim.truth, t_end), np.array([1000, -800, 600]) + days * np.array([60, -40, 30])
    )
    np.testing.assert_allclose(sim.bias_true_nT[-1], true_bias_at(sim.truth, t_end))
    pm = scenario("ep_per_mode")
    sun = pm.telemetry.mode == "sun"
    np.testing.assert_allclose(pm.bias_true_nT[sun][0], [1150.0, -650.0, 750.0])
    np.testing.assert_allclose(pm.bias_true_nT[~sun][0], [1000.0, -800.0, 600.0])


def test_gaps_and_schedule() -> None:
    sim = simulate(
        SimulationSpec(
            start_unix=START,
            hours=6.0,
            step_s=10.0,
            schedule=schedule_for("mixed", ep_hours=1.0, sp_hours=0.5),
            gap_fraction=0.1,
            seed=3,
        )
    )
    t = sim.telemetry.time_unix
    n_full = 6 * 360
    assert 0.85 * n_full < len(t) < 0.93 * n_full
    assert np.max(np.diff(t)) >= 300.0  # gaps of 5-25 min
    assert set(sim.telemetry.mode.tolist()) == {"earth", "sun"}
    assert np.all(np.diff(t) > 0)


def test_rejects_bad_specs() -> None:
    with pytest.raises(ValueError, match="bias_nT"):
        simulate(SimulationSpec(start_unix=START, hours=1, bias_nT=(1.0, 2.0)))
    with pytest.raises(ValueError, match="modes"):
        schedule_for("polar")
    with pytest.raises(ValueError, match="symmetric"):
        simulate(SimulationSpec(start_unix=START, hours=1, scale=np.arange(9.0).reshape(3, 3)))
