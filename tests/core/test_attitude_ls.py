"""attitude_ls on simulated data with known truth (685 km SSO, 10 s cadence, quaternions)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib_core import (
    EstimateResult,
    EstimationConfig,
    EstimationInputError,
    Simulation,
    Telemetry,
    estimate,
    true_bias_at,
)
from calib_core.attitude_ls import estimate_attitude_ls
from calib_core.context import Context
from tests.core.test_twostep import BIAS_TRUE, D_TRUE, _clean_sim
from tests.helpers.sim_cases import RING_CURRENT_NT, assert_honest, scenario


def _cfg(**est: object) -> EstimationConfig:
    return EstimationConfig.from_dict({"estimation": est})


def _run(
    name: str, tm: Telemetry | None = None, cfg: EstimationConfig | None = None, **est: object
) -> tuple[EstimateResult, np.ndarray, Simulation]:
    sim = scenario(name)
    res = estimate(
        tm if tm is not None else sim.telemetry, [sim.tle], cfg or _cfg(**est), "attitude_ls"
    )
    return res, true_bias_at(sim.truth, res.epoch_unix), sim


def test_ep_day_within_10_nT() -> None:
    res, truth, _ = _run("ep_day")
    assert res.method == "attitude_ls"
    assert res.valid_axes.all()
    np.testing.assert_array_less(np.abs(res.bias_nT - truth), 10.0)  # issue: 10 nT per axis
    assert_honest(res, truth)


def test_sp_day_within_35_nT() -> None:
    res, truth, _ = _run("sp_day")
    assert res.valid_axes.all()
    np.testing.assert_array_less(np.abs(res.bias_nT - truth), 35.0)  # external-field floor
    assert_honest(res, truth)


def test_exact_model_recovers_bias_and_scale_through_the_mount() -> None:
    """No noise, no external field: the linear fit is exact, in the magnetometer frame."""
    sim = _clean_sim()
    for per_mode in (False, True):
        cfg = EstimationConfig.from_dict(
            {
                "mount": sim.truth["mount"],
                "estimation": {"per_mode": per_mode, "attitude_ls": {"full": True}},
            }
        )
        res = estimate(sim.telemetry, [sim.tle], cfg, "attitude_ls")
        np.testing.assert_allclose(res.bias_nT, BIAS_TRUE, atol=1e-3)  # nT
        np.testing.assert_allclose(np.array(res.diagnostics["D"]), D_TRUE, atol=1e-7)
        assert res.valid_axes.all()


def test_mounted_sensor_bias_in_magnetometer_frame() -> None:
    sim = scenario("ep_mounted")
    cfg = EstimationConfig.from_dict({"mount": sim.truth["mount"]})
    res, truth, _ = _run("ep_mounted", cfg=cfg)
    assert res.valid_axes.all()
    np.testing.assert_array_less(np.abs(res.bias_nT - truth), 10.0)
    assert_honest(res, truth)
    # ignoring the mount rotates the reference 30 deg away from the data: a gross misfit
    wrong, _, _ = _run("ep_mounted")
    assert wrong.residual_rms_nT is not None and res.residual_rms_nT is not None
    assert wrong.residual_rms_nT > 100.0 * res.residual_rms_nT


def test_full_recovers_one_percent_scale() -> None:
    res, truth, sim = _run("ep_scale", attitude_ls={"full": True})
    D = np.array(res.diagnostics["D"])
    D_true = np.array(sim.truth["scale_matrix"])
    np.testing.assert_allclose(np.diag(D), np.diag(D_true), atol=0.002)  # issue: 0.2 %
    np.testing.assert_allclose(D, D_true, atol=0.002)
    assert res.valid_axes.all()
    np.testing.assert_array_less(np.abs(res.bias_nT - truth), 10.0)
    assert_honest(res, truth)
    # bias only: the omitted scale moves the bias by ~15 nT; the model check says so
    bias_only, _, _ = _run("ep_scale")
    check = bias_only.diagnostics["model_check"]
    assert check["added_to_sigma"] and check["max_D_over_sigma"] > 10.0
    assert_honest(bias_only, truth, floor_nT=0.0)


def test_outliers_are_clipped_and_counted() -> None:
    """Unflag the 1 % torquer-corrupted samples (up to 3,000 nT): the robust fit rejects them."""
    sim = scenario("ep_day")
    corrupted = sim.telemetry.mtq.copy()  # type: ignore[union-attr]
    tm = dataclasses.replace(sim.telemetry, mtq=None)
    res, truth, _ = _run("ep_day", tm=tm)
    clipped = res.diagnostics["samples_clipped"]
    assert int(corrupted.sum()) <= clipped <= int(corrupted.sum()) + 5
    assert res.samples_rejected == clipped
    assert res.samples_used == len(tm) - clipped
    np.testing.assert_array_less(np.abs(res.bias_nT - truth), 10.0)
    assert_honest(res, truth)
    # without rejection the same data give errors of tens of nT
    plain, _, _ = _run("ep_day", tm=tm, attitude_ls={"clip_sigma": 1e9})
    assert plain.diagnostics["samples_clipped"] == 0
    assert np.max(np.abs(plain.bias_nT - truth)) > 10.0


def test_needs_quaternions() -> None:
    sim = scenario("ep_day")
    tm = dataclasses.replace(sim.telemetry, quat_wxyz=None)
    with pytest.raises(EstimationInputError, match="quaternions"):
        estimate(tm, [sim.tle], _cfg(), "attitude_ls")
    with pytest.raises(EstimationInputError, match="quaternions"):
        estimate_attitude_ls(Context(tm, [sim.tle], _cfg().with_method("attitude_ls")))


def test_short_arc_gives_no_valid_axis() -> None:
    """Ten minutes: the bias is observable sample by sample, but the time-correlated error
    (external field, ~25 nT) cannot be measured, so no sigma can be trusted."""
    sim = scenario("ep_day")
    res = estimate(sim.telemetry.select(slice(0, 60)), [sim.tle], _cfg(), "attitude_ls")
    assert not res.valid_axes.any()
    assert "orbit-long" in res.diagnostics["reason"]
    assert res.windows == 1


def test_result_fields() -> None:
    res, _, sim = _run("ep_day")
    assert res.geometric_residual_nT is None
    assert res.poly is not None and res.poly.degree == 0 and res.poly.t0_unix == res.epoch_unix
    np.testing.assert_array_equal(res.poly.coefficients_nT[:, 0], res.bias_nT)
    assert res.samples_used + res.samples_rejected == res.samples_total == len(sim.telemetry)
    assert res.windows == res.diagnostics["covariance"]["batches"]
    assert res.diagnostics["covariance"]["correlation_inflation"] > 1.0
    assert res.residual_rms_nT is not None and 5.0 < res.residual_rms_nT < 60.0
    # per-sample correction: the common bias on every sample
    corr = res.correction_nT(sim.telemetry.time_unix[:5])
    np.testing.assert_allclose(corr, np.broadcast_to(res.bias_nT, (5, 3)))


def test_ring_current_is_co_estimated() -> None:
    """The simulator's uniform -25 nT ring current comes back as q, on an Earth-pointing and a
    Sun-pointing day; without the term it stays in the SP bias along the Sun line (~24 nT)."""
    for name in ("ep_day", "sp_day"):
        res, truth, _ = _run(name)
        q = res.diagnostics["external_field_nT"]
        assert q["determined"]
        assert abs(q["q"] - RING_CURRENT_NT) < 3.0 * q["sigma"] + 1.0, name  # nT
        np.testing.assert_array_less(np.abs(res.bias_nT - truth), 10.0)
        assert_honest(res, truth, floor_nT=0.0)
    none, truth, _ = _run("sp_day", attitude_ls={"external_field": "none"})
    assert "external_field_nT" not in none.diagnostics
    assert abs(none.bias_nT[0] - truth[0]) > 15.0  # the ring current aliased into the bias


def test_ring_current_with_scale_matrix() -> None:
    """D and q together (the product term D q d is iterated): D is then free of the ~1e-3 the
    uncorrected ring current leaves in it."""
    res, truth, sim = _run("ep_scale", attitude_ls={"full": True})
    none, _, _ = _run("ep_scale", attitude_ls={"full": True, "external_field": "none"})
    D_true = np.array(sim.truth["scale_matrix"])
    err = np.abs(np.array(res.diagnostics["D"]) - D_true)
    err_none = np.abs(np.array(none.diagnostics["D"]) - D_true)
    assert np.max(err) < 2e-4 < np.max(err_none)
    q = res.diagnostics["external_field_nT"]
    assert abs(q["q"] - RING_CURRENT_NT) < 3.0 * q["sigma"] + 1.0  # nT
    assert_honest(res, truth, floor_nT=0.0)


@pytest.mark.parametrize("name", ["ep_misaligned", "sp_misaligned"])
def test_misaligned_mounting_is_caught_by_the_model_check(name: str) -> None:
    """A magnetometer mounted 1.05 deg off its configured (identity) mounting: the bias-only
    fit absorbs part of the ~700 nT misalignment error (a rotation, which a symmetric D cannot
    describe). The model check fits the rotation, recovers it (the measured field is rotated
    by mount^T, i.e. by minus the mounting's rotation vector) and adds the bias change to
    sigma, so the error stays inside 3 sigma with no model-error floor."""
    res, truth, _ = _run(name)
    check = res.diagnostics["model_check"]
    assert check["added_to_sigma"]
    np.testing.assert_allclose(check["rotation_deg"], [-0.5, 0.6, -0.7], atol=0.02)
    assert np.max(np.abs(res.bias_nT - truth)) > 25.0  # the error is real
    assert_honest(res, truth, floor_nT=0.0)
    clean, clean_truth, _ = _run(name.replace("misaligned", "day"))
    assert not clean.diagnostics["model_check"]["D_significant"]
    np.testing.assert_allclose(clean.diagnostics["model_check"]["rotation_deg"], 0.0, atol=0.02)
    np.testing.assert_array_less(clean.sigma_nT, 12.0)
    np.testing.assert_array_less(np.abs(clean.bias_nT - clean_truth), 10.0)
