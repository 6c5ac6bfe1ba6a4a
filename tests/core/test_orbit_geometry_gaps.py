"""orbit_geometry on data with gaps, and its housekeeping regressors, on simulated truth.

The orbit-frame field is fitted as a Fourier series in argument of latitude and node longitude
and subtracted, so an orbit with gaps is a window too (docs/methods.md, "orbit_geometry").
Tolerances: on a 3-day EP set with 30 % gaps and a (40, -40, 40) nT/day drift the model-free
along-track bias is within 35 nT (the full-model acceptance figure) and honest
(|error| <= 3 sigma + 5 nT); its geometric residual is below 10 nT (43 nT with whole orbits
without gaps only). A 3-hour arc fits no node-longitude harmonics.
A temperature whose orbit mean varies over days (8 K, 2-day period) with
K = (5, -5, 5) nT/K: K within 3 sigma and 1.5 nT/K (zero, along-track) / 0.5 nT/K (igrf, every
axis), the bias at h_ref honest. A +-12 K orbital cycle: K invalid (not fitted), the bias as
without the regressor.
"""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

from calib_core import (
    EstimateResult,
    EstimationConfig,
    Simulation,
    SimulationSpec,
    Telemetry,
    estimate,
    simulate,
    true_bias_at,
)
from tests.helpers.sim_cases import START, TEMPERATURE_K_NT, gappy_drift_set, temperature_day

K_T = np.array(TEMPERATURE_K_NT)
FLOOR_NT = 5.0


def _gappy() -> Simulation:
    return gappy_drift_set("earth")


@cache
def _slow_temperature() -> Telemetry:
    """The gappy set with a temperature whose orbit mean varies over days (20 +- 8 degC, a
    2-day period, as a beta-angle cycle would) and its term K (T - 20) in the field."""
    tm = _gappy().telemetry
    t = tm.time_unix
    temp = 20.0 + 8.0 * np.sin(2.0 * np.pi * (t - t[0]) / (2.0 * 86400.0))
    return dataclasses.replace(tm, b_nT=tm.b_nT + (temp - 20.0)[:, None] * K_T, temperature_C=temp)


def _cfg(**og: object) -> dict[str, object]:
    return {"orbit_geometry": dict(og)} if og else {}


def _run(tm: Telemetry, sim: Simulation, **est: object) -> EstimateResult:
    cfg = EstimationConfig.from_dict({"estimation": est})
    return estimate(tm, [sim.tle], cfg, method="orbit_geometry")


@pytest.mark.parametrize("degree", [1, "auto"])
def test_gappy_drifting_set_model_free_along_track(degree: object) -> None:
    sim = _gappy()
    r = _run(sim.telemetry, sim, poly_degree=degree)
    err = r.bias_nT - true_bias_at(sim.truth, r.epoch_unix)
    assert r.valid_axes.tolist() == [True, False, False]
    assert abs(err[0]) <= 35.0, (err, r.sigma_nT)
    assert abs(err[0]) <= 3.0 * r.sigma_nT[0] + FLOOR_NT
    assert r.sigma_nT[0] < 35.0
    geo = r.geometric_residual_nT
    assert geo is not None and abs(geo[0]) < 10.0
    # orbits with gaps are windows: ~44 orbits, 5 of them without a gap
    assert r.windows >= 30
    cover = [w["coverage"] for w in r.diagnostics["window_list"]]
    assert min(cover) >= 0.5 and sum(c < 1.0 for c in cover) >= 20
    assert r.diagnostics["orbit_harmonics"]["earth"]["used"] is True
    assert r.poly is not None and r.poly.degree == 1


def test_gappy_set_igrf_every_axis() -> None:
    sim = _gappy()
    r = _run(sim.telemetry, sim, poly_degree=1, **_cfg(reference_mean="igrf"))
    err = r.bias_nT - true_bias_at(sim.truth, r.epoch_unix)
    assert r.valid_axes.all()
    assert np.all(np.abs(err) <= 15.0), err
    assert np.all(np.abs(err) <= 3.0 * r.sigma_nT + FLOOR_NT)


def test_a_short_arc_resolves_no_node_longitude_harmonics() -> None:
    """Three hours span 45 deg of node longitude: harmonics in lambda would inflate the bias
    variance (x 10^2-10^6), so only the u profile (M = 0) is fitted; at 60 s cadence there are
    too few points (10 per unknown) even for that, and the windows are the whole orbits
    without gaps, as without the series. Honest either way."""
    for step_s, used in ((10.0, True), (60.0, False)):
        sim = simulate(SimulationSpec(start_unix=START, hours=3.0, step_s=step_s, seed=2))
        r = _run(sim.telemetry, sim)
        diag = r.diagnostics["orbit_harmonics"]["earth"]
        assert diag["used"] is used
        if used:
            assert diag["harmonics_u_lambda"] == [8, 0] and diag["variance_inflation"] <= 3.0
        assert r.windows == 1 and r.diagnostics["window_list"][0]["coverage"] > 0.999
        err = r.bias_nT - true_bias_at(sim.truth, r.epoch_unix)
        v = r.valid_axes
        assert np.all(np.abs(err[v]) <= 3.0 * r.sigma_nT[v] + FLOOR_NT)


@pytest.mark.parametrize(("reference_mean", "tol"), [("zero", 1.5), ("igrf", 0.5)])
def test_temperature_varying_over_days_is_recovered(reference_mean: str, tol: float) -> None:
    sim = _gappy()
    r = _run(
        _slow_temperature(),
        sim,
        poly_degree=1,
        regressors=["temperature"],
        **_cfg(reference_mean=reference_mean),
    )
    assert r.regressors is not None
    k = r.regressors["temperature"]
    v = r.valid_axes
    assert np.array_equal(np.asarray(k["valid"]), v)  # K where the rows determine the axis
    assert v[0] and (reference_mean == "zero" or v.all())
    coef, sig = np.array(k["coefficients"]), np.array(k["sigma"])
    assert np.all(np.abs(coef - K_T)[v] <= tol), coef
    assert np.all(np.abs(coef - K_T)[v] <= 3.0 * sig[v])
    # h_ref is the mean of the window values; the bias is the bias at h_ref
    assert 15.0 < k["reference"] < 25.0 and k["std"] > 4.0
    truth = true_bias_at(sim.truth, r.epoch_unix) + (k["reference"] - 20.0) * K_T
    err = r.bias_nT - truth
    assert np.all(np.abs(err[v]) <= 3.0 * r.sigma_nT[v] + FLOOR_NT), (err, r.sigma_nT)
    assert np.all(np.abs(err[v]) <= 35.0)


def test_without_the_regressor_the_slow_temperature_term_widens_sigma() -> None:
    """Left out, the +-40 nT temperature term scatters the windows: sigma grows (at least
    twice that with the regressor) and the error stays inside it."""
    sim = _gappy()
    without = _run(_slow_temperature(), sim, poly_degree=1)
    with_k = _run(_slow_temperature(), sim, poly_degree=1, regressors=["temperature"])
    err = without.bias_nT - true_bias_at(sim.truth, without.epoch_unix)
    assert without.sigma_nT[0] > 2.0 * with_k.sigma_nT[0], (without.sigma_nT, with_k.sigma_nT)
    assert abs(err[0]) <= 3.0 * without.sigma_nT[0] + FLOOR_NT


@pytest.mark.parametrize("reference_mean", ["zero", "igrf"])
def test_an_orbital_temperature_cycle_is_undetermined(reference_mean: str) -> None:
    """+-12 K at the orbital period: it cancels in the window averages (its term with the
    field's harmonics), so K is reported invalid and not fitted, and the bias is honest and the
    same as without the regressor."""
    sim = temperature_day()
    og = _cfg(reference_mean=reference_mean)
    r = _run(sim.telemetry, sim, regressors=["temperature"], **og)
    plain = _run(sim.telemetry, sim, **og)
    assert r.regressors is not None
    k = r.regressors["temperature"]
    assert k["valid"] == [False] * 3 and k["coefficients"] == [0.0] * 3
    assert "orbit averaging" in k["reason"] and k["std"] < 0.5
    truth = true_bias_at(sim.truth, r.epoch_unix) + (k["reference"] - 20.0) * K_T
    err = r.bias_nT - truth
    v = r.valid_axes
    assert v[0]
    assert np.all(np.abs(err[v]) <= 3.0 * r.sigma_nT[v] + FLOOR_NT), (err, r.sigma_nT)
    np.testing.assert_allclose(r.bias_nT, plain.bias_nT, atol=1e-6)
