"""twostep (Alonso & Shuster 2002) on simulated data with known truth (685 km SSO, 10 s cadence)."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest
from pydantic import ValidationError

from app.spacecraft_config import SpacecraftConfig
from calib_core import (
    EstimateResult,
    EstimationConfig,
    Simulation,
    SimulationSpec,
    Telemetry,
    estimate,
    schedule_for,
    simulate,
    true_bias_at,
)
from tests.helpers.sim_cases import RING_CURRENT_NT, START, assert_honest, scenario

#: scale/non-orthogonality of the exactness checks (symmetric, magnetometer frame)
D_TRUE = np.array([[0.01, 0.002, -0.001], [0.002, -0.005, 0.003], [-0.001, 0.003, 0.008]])
BIAS_TRUE = np.array([1000.0, -800.0, 600.0])


def _cfg(**est: object) -> EstimationConfig:
    return EstimationConfig.from_dict({"estimation": est})


def _run(
    name: str, tm: Telemetry | None = None, **est: object
) -> tuple[EstimateResult, np.ndarray, Simulation]:
    sim = scenario(name)
    res = estimate(tm if tm is not None else sim.telemetry, [sim.tle], _cfg(**est), "twostep")
    return res, true_bias_at(sim.truth, res.epoch_unix), sim


@cache
def _clean_sim() -> Simulation:
    """No noise, no external field, no torquer samples: the model is exact."""
    c, s = np.cos(0.5), np.sin(0.5)
    return simulate(
        SimulationSpec(
            start_unix=START,
            hours=24.0,
            step_s=60.0,
            schedule=schedule_for("mixed", ep_hours=3.0, sp_hours=3.0),
            noise_nT=0.0,
            external_nT=0.0,
            mtq_fraction=0.0,
            scale=D_TRUE,
            mount=((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0)),
            bias_nT=tuple(BIAS_TRUE),
        )
    )


def test_ep_day_within_10_nT() -> None:
    res, truth, _ = _run("ep_day")
    assert res.method == "twostep"
    assert res.valid_axes.all()
    np.testing.assert_array_less(np.abs(res.bias_nT - truth), 10.0)  # issue: 10 nT per axis
    assert_honest(res, truth)


def test_sp_day_within_35_nT() -> None:
    res, truth, _ = _run("sp_day")
    assert res.valid_axes.all()
    np.testing.assert_array_less(np.abs(res.bias_nT - truth), 35.0)  # external-field floor
    assert_honest(res, truth)


def test_exact_model_recovers_bias_and_scale() -> None:
    """Without noise or external field, b and the full symmetric D come back exactly."""
    sim = _clean_sim()
    cfg = EstimationConfig.from_dict(
        {"mount": sim.truth["mount"], "estimation": {"twostep": {"full": True}}}
    )
    res = estimate(sim.telemetry, [sim.tle], cfg, "twostep")
    np.testing.assert_allclose(res.bias_nT, BIAS_TRUE, atol=0.05)  # nT
    np.testing.assert_allclose(np.array(res.diagnostics["D"]), D_TRUE, atol=1e-5)
    assert res.valid_axes.all()
    assert res.residual_rms_nT is not None and res.residual_rms_nT < 0.05


def test_attitude_and_mounting_do_not_matter() -> None:
    """Magnitudes only: no quaternions, or any mounting matrix, gives the same estimate."""
    sim = scenario("ep_day")
    base, _, _ = _run("ep_day")
    no_q, _, _ = _run("ep_day", tm=dataclasses.replace(sim.telemetry, quat_wxyz=None))
    np.testing.assert_allclose(no_q.bias_nT, base.bias_nT, atol=1e-6)
    np.testing.assert_allclose(no_q.sigma_nT, base.sigma_nT, rtol=1e-9)
    mounted = EstimationConfig.from_dict({"mount": [[0, -1, 0], [1, 0, 0], [0, 0, 1]]})
    res = estimate(sim.telemetry, [sim.tle], mounted, "twostep")
    np.testing.assert_allclose(res.bias_nT, base.bias_nT, atol=1e-6)


def test_rotated_sensor_frame_rotates_the_bias() -> None:
    """Invariant: rotating every sample by Q rotates the estimate by Q (|Q B| = |B|)."""
    sim = scenario("ep_day")
    base, _, _ = _run("ep_day")
    c, s = np.cos(0.7), np.sin(0.7)
    Q = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]) @ np.array(
        [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    )
    tm = dataclasses.replace(sim.telemetry, b_nT=sim.telemetry.b_nT @ Q.T)
    rot, _, _ = _run("ep_day", tm=tm)
    # only the per-axis white-noise estimate (weights) differs: far below sigma
    np.testing.assert_allclose(rot.bias_nT, Q @ base.bias_nT, atol=0.5)


def test_full_recovers_one_percent_scale() -> None:
    res, truth, sim = _run("ep_scale", twostep={"full": True})
    D = np.array(res.diagnostics["D"])
    D_true = np.array(sim.truth["scale_matrix"])
    np.testing.assert_allclose(np.diag(D), np.diag(D_true), atol=0.002)  # issue: 0.2 %
    np.testing.assert_allclose(D, D_true, atol=0.002)
    assert np.array(res.diagnostics["D_sigma"]).shape == (3, 3)
    assert res.valid_axes.all()
    np.testing.assert_array_less(np.abs(res.bias_nT - truth), 10.0)
    assert_honest(res, truth)
    # without D, the 1 % scale error stays in the residuals
    bias_only, _, _ = _run("ep_scale")
    assert bias_only.residual_rms_nT is not None and res.residual_rms_nT is not None
    assert bias_only.residual_rms_nT > 2.0 * res.residual_rms_nT
    assert "D" not in bias_only.diagnostics
    # ... and the model check (a fit with D beside the bias-only one) widens the bias-only
    # sigma by what the omitted scale moved the bias: the cross-track axis becomes invalid
    assert bias_only.diagnostics["model_check"]["added_to_sigma"]
    assert not bias_only.valid_axes[1]
    assert_honest(bias_only, truth)


def test_short_arc_is_not_observable() -> None:
    """Ten minutes of data: the field direction hardly changes, so the information matrix is
    nearly singular; its sigma says so and no axis is valid."""
    sim = scenario("ep_day")
    tm = sim.telemetry.select(slice(0, 60))
    res = estimate(tm, [sim.tle], _cfg(), "twostep")
    assert not res.valid_axes.any()
    assert np.all(res.sigma_nT > res.config["max_sigma_nT"])
    assert "reason" in res.diagnostics
    assert_honest(res, true_bias_at(sim.truth, res.epoch_unix))


def test_unflagged_torquer_samples_are_clipped() -> None:
    sim = scenario("ep_day")
    corrupted = int(sim.telemetry.mtq.sum())  # type: ignore[union-attr]
    res, truth, _ = _run("ep_day", tm=dataclasses.replace(sim.telemetry, mtq=None))
    clipped = res.diagnostics["samples_clipped"]
    # a disturbance nearly perpendicular to B hardly changes |B|: most, not all, are caught
    assert 0.9 * corrupted <= clipped <= 1.1 * corrupted
    assert res.samples_rejected == clipped
    np.testing.assert_array_less(np.abs(res.bias_nT - truth), 10.0)
    assert_honest(res, truth)


def test_result_fields() -> None:
    res, _, sim = _run("ep_day")
    tm = sim.telemetry
    used = ~tm.mtq  # type: ignore[operator]
    assert res.geometric_residual_nT is None
    assert res.per_mode is None
    assert res.valid_to_unix == res.epoch_unix == float(tm.time_unix[used][-1])
    assert res.valid_from_unix == float(tm.time_unix[used][0])
    assert res.poly is not None and res.poly.degree == 0
    assert res.poly.t0_unix == res.epoch_unix
    np.testing.assert_array_equal(res.poly.coefficients_nT[:, 0], res.bias_nT)
    assert res.samples_total == len(tm)
    assert res.samples_used + res.samples_rejected == res.samples_total
    assert res.samples_rejected == int(tm.mtq.sum())  # type: ignore[union-attr]
    assert res.windows == res.diagnostics["covariance"]["batches"] == 15  # 24 h / 98.4 min
    assert res.residual_rms_nT is not None and 5.0 < res.residual_rms_nT < 60.0
    assert res.config["method"] == "twostep"
    d = res.to_dict()
    assert d["epoch"] == d["valid_to"]
    back = EstimateResult.from_dict(d)
    np.testing.assert_allclose(back.bias_nT, res.bias_nT)
    # the reported sigma includes the reference-field model error
    assert np.all(res.sigma_nT >= res.config["model_error_nT"])


def test_ring_current_is_co_estimated() -> None:
    """The simulator's uniform -25 nT ring current comes back as q, on an Earth-pointing and a
    Sun-pointing day; without the term it stays in the SP bias along the Sun line (~24 nT)."""
    for name in ("ep_day", "sp_day"):
        res, truth, _ = _run(name)
        q = res.diagnostics["external_field_nT"]
        assert q["determined"] and q["prior_sigma"] == 100.0
        assert abs(q["q"] - RING_CURRENT_NT) < 3.0 * q["sigma"] + 1.0, name  # nT
        np.testing.assert_array_less(np.abs(res.bias_nT - truth), 10.0)
        assert_honest(res, truth, floor_nT=0.0)
    none, truth, _ = _run("sp_day", twostep={"external_field": "none"})
    assert "external_field_nT" not in none.diagnostics
    assert abs(none.bias_nT[0] - truth[0]) > 15.0  # the ring current aliased into the bias


def test_external_field_configuration() -> None:
    assert EstimationConfig().twostep.external_field == "ring_current"
    assert EstimationConfig().attitude_ls.external_field == "ring_current"
    cfg = _cfg(twostep={"external_field": "none"}, attitude_ls={"external_field": "none"})
    assert cfg.to_dict()["twostep"]["external_field"] == "none"
    with pytest.raises(ValueError, match="external_field must be one of"):
        _cfg(twostep={"external_field": "dst"})
    schema = SpacecraftConfig.model_validate({"estimation": {"twostep": {}}})
    assert schema.to_estimation_config().twostep.external_field == "ring_current"
    with pytest.raises(ValidationError, match="external_field"):
        SpacecraftConfig.model_validate(
            {"estimation": {"attitude_ls": {"external_field": "magnetopause"}}}
        )
