"""The full sensor model on simulated truth: drift polynomial for every method (fixed degree and
"auto"), housekeeping regressors K, the time shift dt, and what is reported invalid.

Tolerances are the acceptance figures of the model (docs/methods.md, "The full sensor model"):
epoch bias within 35 nT on a 3-day 30 %-gap set drifting 40 nT/day; within 15 nT and K within
10 % for a 5 nT/K temperature coefficient over a +-12 K orbital cycle; every valid term honest:
|error| <= 3 sigma + a 5 nT floor (bias) / 3 sigma (K, dt).
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from calib_core import (
    EstimationConfig,
    EstimationInputError,
    Simulation,
    SimulationSpec,
    estimate,
    simulate,
    true_bias_at,
)
from tests.helpers.sim_cases import START, TEMPERATURE_K_NT, gappy_drift_set, temperature_day

K_T = np.array(TEMPERATURE_K_NT)
FLOOR_NT = 5.0


@cache
def _temperature_day(time_shift_s: float = 0.0) -> Simulation:
    return temperature_day(time_shift_s)


CASES = [
    ("orbit_geometry", {"orbit_geometry": {"reference_mean": "igrf"}}, "earth"),
    ("orbit_geometry", {}, "earth"),  # model-free: the along-track axis only
    ("twostep", {}, "earth"),
    ("attitude_ls", {}, "earth"),
    ("twostep", {"per_mode": True}, "mixed"),
    ("attitude_ls", {"per_mode": True}, "mixed"),
]


@pytest.mark.parametrize("degree", [1, "auto"])
@pytest.mark.parametrize(("method", "extra", "schedule"), CASES)
def test_drift_for_every_method(method: str, extra: dict, schedule: str, degree: object) -> None:
    sim = gappy_drift_set(schedule)
    cfg = EstimationConfig.from_dict({"estimation": {"poly_degree": degree, **extra}})
    r = estimate(sim.telemetry, [sim.tle], cfg, method=method)
    assert r.valid_axes.any()
    err = r.bias_nT - true_bias_at(sim.truth, r.epoch_unix)
    v = r.valid_axes
    assert np.all(np.abs(err[v]) <= 35.0), (err, r.sigma_nT)
    assert np.all(np.abs(err[v]) <= 3.0 * r.sigma_nT[v] + FLOOR_NT)
    assert r.poly is not None and r.poly.degree == 1  # auto: a linear drift is chosen
    assert r.poly.t0_unix == r.epoch_unix
    # the drift rate per second, within 3 sigma of 40 nT/day on valid axes
    rate = r.poly.coefficients_nT[:, 1] * 86400.0
    if r.poly.covariance_nT2 is not None:
        rate_sigma = np.sqrt(r.poly.covariance_nT2[:, 1, 1]) * 86400.0
        assert np.all(np.abs(rate[v] - np.array([40, -40, 40])[v]) <= 3 * rate_sigma[v] + 2.0)
    if degree == "auto":
        sel = r.poly.degree_selection
        assert sel is not None and sel["chosen"] == 1
        assert sel["tested"][0]["significant"] and not sel["tested"][1]["significant"]
        assert "F-test" in sel["test"]
        assert r.to_dict()["poly"]["degree_selection"]["chosen"] == 1


@pytest.mark.parametrize("degree", [1, "auto"])
def test_model_free_drift_is_honest_on_gappy_data(degree: object) -> None:
    """mu = zero on 30 % gaps: orbits with gaps are windows too (the orbit-frame harmonics
    are subtracted), so the along-track axis is valid, within 35 nT and honest; radial and
    cross-track stay invalid (their orbit means do not vanish)."""
    sim = gappy_drift_set("earth")
    cfg = EstimationConfig.from_dict({"estimation": {"poly_degree": degree}})
    r = estimate(sim.telemetry, [sim.tle], cfg, method="orbit_geometry")
    err = r.bias_nT - true_bias_at(sim.truth, r.epoch_unix)
    assert r.valid_axes.tolist() == [True, False, False]
    assert abs(err[0]) <= 3.0 * r.sigma_nT[0] + FLOOR_NT
    assert abs(err[0]) <= 35.0 and r.sigma_nT[0] < 35.0
    assert r.windows >= 30  # of ~44 orbits (whole orbits without gaps: 5)


def test_a_constant_on_drifting_data_is_worse_and_says_so() -> None:
    sim = gappy_drift_set("earth")
    cfg = EstimationConfig.from_dict({"estimation": {"poly_degree": 0}})
    r = estimate(sim.telemetry, [sim.tle], cfg, method="attitude_ls")
    err = r.bias_nT - true_bias_at(sim.truth, r.epoch_unix)
    assert np.all(np.abs(err) > 35.0)  # a constant lags the drift by ~60 nT
    assert r.diagnostics["drift_check"]["significant"] == [True, True, True]
    assert np.all(np.abs(err) <= 3.0 * r.sigma_nT + FLOOR_NT)  # honest through the check


@pytest.mark.parametrize("method", ["twostep", "attitude_ls"])
def test_temperature_regressor(method: str) -> None:
    sim = _temperature_day()
    cfg = EstimationConfig.from_dict({"estimation": {"regressors": ["temperature"]}})
    r = estimate(sim.telemetry, [sim.tle], cfg, method=method)
    assert r.regressors is not None
    k = r.regressors["temperature"]
    # the truth at the estimate's h_ref: b(epoch) at temperature h_ref
    truth = true_bias_at(sim.truth, r.epoch_unix) + (k["reference"] - 20.0) * K_T
    err = r.bias_nT - truth
    assert np.all(r.valid_axes) and np.all(np.abs(err) <= 15.0), err
    assert np.all(k["valid"])
    coef, sig = np.array(k["coefficients"]), np.array(k["sigma"])
    assert np.all(np.abs(coef - K_T) <= 0.1 * np.abs(K_T)), coef
    assert np.all(np.abs(coef - K_T) <= 3.0 * sig)
    assert abs(k["reference"] - 20.0) < 1.0  # the mean of a +-12 K sine about 20 degC


def test_without_the_regressor_twostep_errs() -> None:
    sim = _temperature_day()
    r = estimate(sim.telemetry, [sim.tle], EstimationConfig.from_dict({}), method="twostep")
    err = r.bias_nT - true_bias_at(sim.truth, r.epoch_unix)
    assert np.max(np.abs(err)) > 30.0


def test_a_regressor_without_variation_is_invalid_not_fitted() -> None:
    sim = gappy_drift_set("earth")
    tm = sim.telemetry
    tm.hk["hk_heater_A"] = np.full(len(tm), 0.25) + 1e-6 * np.sin(np.arange(len(tm)))
    cfg = EstimationConfig.from_dict(
        {"estimation": {"regressors": ["hk_heater_A"], "poly_degree": 1}}
    )
    try:
        r = estimate(tm, [sim.tle], cfg, method="attitude_ls")
    finally:
        del tm.hk["hk_heater_A"]
    k = r.regressors["hk_heater_A"]  # type: ignore[index]
    assert k["valid"] == [False, False, False]
    assert k["coefficients"] == [0.0, 0.0, 0.0] and "too little variation" in k["reason"]
    assert np.all(r.valid_axes)  # the bias stays determined


def test_a_missing_regressor_column_is_a_clear_error() -> None:
    sim = _temperature_day()
    cfg = EstimationConfig.from_dict({"estimation": {"regressors": ["hk_battery_A"]}})
    with pytest.raises(EstimationInputError, match="hk_battery_A"):
        estimate(sim.telemetry, [sim.tle], cfg, method="twostep")


def test_time_shift_is_recovered() -> None:
    sim = _temperature_day(time_shift_s=0.3)
    cfg = EstimationConfig.from_dict(
        {"estimation": {"regressors": ["temperature"], "attitude_ls": {"time_shift": True}}}
    )
    r = estimate(sim.telemetry, [sim.tle], cfg, method="attitude_ls")
    ts = r.time_shift_s
    assert ts is not None and ts["valid"]
    assert abs(ts["value"] - 0.3) <= 3.0 * ts["sigma"] and ts["sigma"] < 0.1, ts
    assert r.to_dict()["time_shift_s"] == ts
    off = estimate(sim.telemetry, [sim.tle], cfg.with_method("attitude_ls"), method="twostep")
    assert off.time_shift_s is None  # twostep has no attitude: no time shift


def test_scale_is_reported_with_validity() -> None:
    sim = simulate(
        SimulationSpec(start_unix=START, hours=24.0, step_s=10.0, scale=(0.01, -0.005, 0.008))
    )
    cfg = EstimationConfig.from_dict({"estimation": {"attitude_ls": {"full": True}}})
    r = estimate(sim.telemetry, [sim.tle], cfg, method="attitude_ls")
    assert r.scale is not None
    D, sig, valid = (np.array(r.scale[k]) for k in ("matrix", "sigma", "valid"))
    truth = np.diag([0.01, -0.005, 0.008])
    assert valid.all()
    assert np.all(np.abs(D - truth) <= 3.0 * sig + 2e-4)


def test_housekeeping_columns_parse_from_csv_and_json() -> None:
    import json

    from app.telemetry_io import parse_pass, write_pass_csv
    from calib_core import Telemetry

    tm = Telemetry(
        time_unix=np.arange(5.0) * 10 + START,
        b_nT=np.full((5, 3), 100.0),
        mode=np.array(["earth"] * 5),
        hk={"hk_mtq_x_A": np.arange(5) * 0.1},
    )
    csv_back = parse_pass(write_pass_csv(tm), "text/csv")
    assert np.array_equal(csv_back.hk["hk_mtq_x_A"], tm.hk["hk_mtq_x_A"])
    body = {
        "time": tm.time_unix.tolist(),
        "bx": [100.0] * 5,
        "by": [100.0] * 5,
        "bz": [100.0] * 5,
        "mode": ["earth"] * 5,
        "hk_battery_A": [1.0, 2.0, 3.0, 4.0, 5.0],
    }
    js = parse_pass(json.dumps(body).encode(), "application/json")
    assert js.hk["hk_battery_A"].tolist() == [1.0, 2.0, 3.0, 4.0, 5.0]


K_BAT = np.array([25.0, -20.0, 15.0])


@cache
def _battery_day() -> Simulation:
    return simulate(
        SimulationSpec(
            start_unix=START,
            hours=24.0,
            step_s=10.0,
            battery_current_amplitude_A=2.0,
            battery_coeff_nT_per_A=tuple(K_BAT),
            seed=5,
        )
    )


@pytest.mark.parametrize("method", ["twostep", "attitude_ls"])
def test_a_current_regressor_is_recovered(method: str) -> None:
    """hk_battery_A (+-2 A, smoothed square wave of the orbit): K within 10 % and 3 sigma."""
    sim = _battery_day()
    cfg = EstimationConfig.from_dict({"estimation": {"regressors": ["hk_battery_A"]}})
    r = estimate(sim.telemetry, [sim.tle], cfg, method=method)
    k = r.regressors["hk_battery_A"]  # type: ignore[index]
    coef, sig = np.array(k["coefficients"]), np.array(k["sigma"])
    assert np.all(k["valid"])
    assert np.all(np.abs(coef - K_BAT) <= 0.1 * np.abs(K_BAT)), coef
    assert np.all(np.abs(coef - K_BAT) <= 3.0 * sig)
    truth = true_bias_at(sim.truth, r.epoch_unix) + k["reference"] * K_BAT  # b at h_ref
    assert np.all(np.abs(r.bias_nT - truth) <= 3.0 * r.sigma_nT + FLOOR_NT)


@cache
def _torquer_day() -> Simulation:
    return simulate(
        SimulationSpec(
            start_unix=START,
            hours=24.0,
            step_s=10.0,
            mtq_current_column=True,
            mtq_fraction=0.05,
            seed=6,
        )
    )


@pytest.mark.parametrize("method", ["twostep", "attitude_ls"])
def test_mtq_regress_keeps_torquer_samples_and_recovers_k(method: str) -> None:
    """mtq: regress keeps the 5 % torquer samples and fits their field K_mtq I (3000 nT/A
    along the coil direction of the simulation), within 3 % and 3 sigma."""
    sim = _torquer_day()
    n_mtq = int(np.count_nonzero(sim.telemetry.mtq))
    k_true = np.array(sim.truth["regressors"]["hk_mtq_A"]["coefficients_nT_per_unit"])
    runs = {}
    for mtq in ("exclude", "regress"):
        cfg = EstimationConfig.from_dict({"estimation": {"regressors": ["hk_mtq_A"], "mtq": mtq}})
        runs[mtq] = estimate(sim.telemetry, [sim.tle], cfg, method=method)
    kept = runs["regress"].samples_used - runs["exclude"].samples_used
    assert kept == n_mtq
    k = runs["regress"].regressors["hk_mtq_A"]  # type: ignore[index]
    coef, sig = np.array(k["coefficients"]), np.array(k["sigma"])
    assert np.all(k["valid"])
    assert np.all(np.abs(coef - k_true) <= 0.03 * np.abs(k_true)), coef
    assert np.all(np.abs(coef - k_true) <= 3.0 * sig)
    # the bias at h_ref (the mean current) and, excluding, at 0 A: both honest
    r = runs["regress"]
    truth = true_bias_at(sim.truth, r.epoch_unix) + k["reference"] * k_true
    assert np.all(np.abs(r.bias_nT - truth) <= 3.0 * r.sigma_nT + FLOOR_NT)
    assert runs["exclude"].regressors["hk_mtq_A"]["valid"] == [False] * 3  # type: ignore[index]


def test_orbit_geometry_fits_no_torquer_k_and_says_why() -> None:
    """The torquer samples stay out of the windows, so the torquer current never varies
    there: K_mtq is reported invalid, not fitted, and the bias is that without regressors."""
    sim = _torquer_day()
    cfg = EstimationConfig.from_dict({"estimation": {"regressors": ["hk_mtq_A"], "mtq": "regress"}})
    r = estimate(sim.telemetry, [sim.tle], cfg, method="orbit_geometry")
    plain = estimate(sim.telemetry, [sim.tle], EstimationConfig.from_dict({}), "orbit_geometry")
    assert r.regressors is not None
    k = r.regressors["hk_mtq_A"]
    assert k["valid"] == [False] * 3 and k["coefficients"] == [0.0] * 3
    assert "too little variation" in k["reason"]
    assert "excluded" in r.diagnostics["regressors"]["mtq"]
    # the torquer samples stay out: the same windows and bias as without regressors
    assert r.samples_used == plain.samples_used
    np.testing.assert_allclose(r.bias_nT, plain.bias_nT, atol=1e-6)  # zero K column
