"""Per-mode bias (``per_mode: true``) for the three estimators.

Scenario ``ep_per_mode``: 12 h Earth-pointing then 12 h Sun-pointing, 10 s cadence; the bias is
(1000, -800, 600) nT in EP and (1150, -650, 750) nT in SP (150 nT apart on every axis).
"""

from __future__ import annotations

import numpy as np
import pytest

from calib_core import EstimateResult, EstimationConfig, estimate, true_bias_at
from tests.helpers.sim_cases import RING_CURRENT_NT, assert_honest, scenario

METHODS = ("orbit_geometry", "twostep", "attitude_ls")
#: issue 5: each mode's bias within 35 nT
TOL_NT = 35.0


def _run(method: str, per_mode: bool, full: bool = False) -> EstimateResult:
    sim = scenario("ep_per_mode")
    est: dict[str, object] = {
        "per_mode": per_mode,
        # the model-free reference determines only the along-track axis (method.md §2)
        "orbit_geometry": {"reference_mean": "igrf"},
    }
    if method != "orbit_geometry":
        est[method] = {"full": full}
    return estimate(
        sim.telemetry, [sim.tle], EstimationConfig.from_dict({"estimation": est}), method
    )


def _truth(mode: str, epoch: float) -> np.ndarray:
    return true_bias_at(scenario("ep_per_mode").truth, epoch, mode)


@pytest.mark.parametrize("method", METHODS)
def test_each_mode_recovered(method: str) -> None:
    res = _run(method, per_mode=True)
    assert res.per_mode is not None and set(res.per_mode) == {"earth", "sun"}
    for mode, mb in res.per_mode.items():
        truth = _truth(mode, res.epoch_unix)
        assert mb.valid_axes.all(), mode
        err = np.abs(mb.bias_nT - truth)
        np.testing.assert_array_less(err, TOL_NT, err_msg=f"{method} {mode}")
        assert_honest(mb, truth)
        assert mb.poly is not None and mb.poly.t0_unix == res.epoch_unix


def test_twostep_cross_track_needs_the_ring_current_term() -> None:
    """Without the co-estimated ring current, magnitudes alone leave the uniform -25 nT field in
    the cross-track bias of 12 h of Earth-pointing data (~50 nT); the sigma (~25 nT) says so."""
    sim = scenario("ep_per_mode")
    est = {"per_mode": True, "twostep": {"external_field": "none"}}
    res = estimate(
        sim.telemetry, [sim.tle], EstimationConfig.from_dict({"estimation": est}), "twostep"
    )
    assert res.per_mode is not None
    ep = res.per_mode["earth"]
    err = np.abs(ep.bias_nT - _truth("earth", res.epoch_unix))
    assert err[1] > TOL_NT and ep.sigma_nT[1] > 20.0
    assert_honest(ep, _truth("earth", res.epoch_unix))
    with_term = _run("twostep", per_mode=True)
    assert with_term.per_mode is not None
    ep_q = with_term.per_mode["earth"]
    assert abs(ep_q.bias_nT[1] - _truth("earth", res.epoch_unix)[1]) < 10.0  # nT
    q = with_term.diagnostics["external_field_nT"]
    assert abs(q["q"] - RING_CURRENT_NT) < 3.0 * q["sigma"] + 1.0  # nT


@pytest.mark.parametrize("method", METHODS)
def test_common_bias_errs_by_the_mode_difference(method: str) -> None:
    """One bias for both modes fits neither (method.md §5: per-mode estimation is required)."""
    common = _run(method, per_mode=False)
    per_mode = _run(method, per_mode=True)
    assert common.per_mode is None and per_mode.per_mode is not None
    truth = {m: _truth(m, common.epoch_unix) for m in ("earth", "sun")}
    if method != "twostep":
        # a linear fit lands near the time-weighted mean of the two biases, so it misses each
        # mode by about half of the 150 nT difference, on every axis
        for mode in truth:
            miss = np.abs(common.bias_nT - truth[mode])
            np.testing.assert_allclose(miss, 75.0, atol=TOL_NT, err_msg=mode)
    for mode in truth:
        worst_common = np.max(np.abs(common.bias_nT - truth[mode]))
        worst_mode = np.max(np.abs(per_mode.per_mode[mode].bias_nT - truth[mode]))
        assert worst_common > TOL_NT + 20.0
        assert worst_common > worst_mode + 20.0, mode
    # the data show the misfit: the residual against IGRF-14 grows several-fold
    assert common.residual_rms_nT is not None and per_mode.residual_rms_nT is not None
    assert common.residual_rms_nT > 3.0 * per_mode.residual_rms_nT


@pytest.mark.parametrize("method", ["twostep", "attitude_ls"])
def test_common_bias_is_the_time_weighted_mean(method: str) -> None:
    res = _run(method, per_mode=True)
    assert res.per_mode is not None
    seconds = {
        m: float(np.count_nonzero(scenario("ep_per_mode").telemetry.mode == m))
        for m in res.per_mode
    }
    total = sum(seconds.values())
    want = sum(seconds[m] / total * res.per_mode[m].bias_nT for m in res.per_mode)
    # torquer samples are excluded per mode, so the weights differ from the raw counts by ~1 %
    np.testing.assert_allclose(res.bias_nT, want, atol=2.0)
    valid_all = np.logical_and.reduce([mb.valid_axes for mb in res.per_mode.values()])
    np.testing.assert_array_equal(res.valid_axes, valid_all)


def test_per_mode_with_common_scale_matrix() -> None:
    res = _run("attitude_ls", per_mode=True, full=True)
    assert res.per_mode is not None
    D = np.array(res.diagnostics["D"])
    np.testing.assert_allclose(D, 0.0, atol=0.002)  # no scale error in this scenario
    for mode, mb in res.per_mode.items():
        truth = _truth(mode, res.epoch_unix)
        np.testing.assert_array_less(np.abs(mb.bias_nT - truth), TOL_NT)
        assert_honest(mb, truth)


def test_correction_uses_each_samples_mode() -> None:
    res = _run("attitude_ls", per_mode=True)
    tm = scenario("ep_per_mode").telemetry
    idx = np.array([0, len(tm) - 1])
    assert tm.mode[idx].tolist() == ["earth", "sun"]
    corr = res.correction_nT(tm.time_unix[idx], tm.mode[idx])
    assert res.per_mode is not None
    np.testing.assert_allclose(corr[0], res.per_mode["earth"].bias_nT)
    np.testing.assert_allclose(corr[1], res.per_mode["sun"].bias_nT)
    d = res.to_dict()["per_mode"]
    assert set(d) == {"earth", "sun"} and set(d["earth"]) >= {"bias_nT", "sigma_nT", "valid_axes"}
