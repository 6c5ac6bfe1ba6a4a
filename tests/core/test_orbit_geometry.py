"""orbit_geometry on simulated data with known truth (685 km SSO, 10 s cadence)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib_core import EstimationConfig, Telemetry, estimate, true_bias_at
from calib_core.context import Context
from calib_core.orbit_geometry import find_windows
from tests.helpers.sim_cases import assert_honest, scenario


def _cfg(mount: object = None, **og: object) -> EstimationConfig:
    cfg: dict[str, object] = {"estimation": {"orbit_geometry": og}}
    if mount is not None:
        cfg["mount"] = mount
    return EstimationConfig.from_dict(cfg)


def _run(name: str, tm: Telemetry | None = None, **og: object):  # type: ignore[no-untyped-def]
    sim = scenario(name)
    cfg = _cfg(mount=sim.truth["mount"], **og)
    res = estimate(tm if tm is not None else sim.telemetry, [sim.tle], cfg)
    truth = true_bias_at(sim.truth, res.epoch_unix)
    return res, truth, sim


def test_ep_day_zero_reference_determines_along_track_only() -> None:
    res, truth, _ = _run("ep_day", reference_mean="zero")
    assert res.valid_axes.tolist() == [True, False, False]
    assert abs(res.bias_nT[0] - truth[0]) < 20.0  # issue tolerance: along-track within 20 nT
    # the other two axes are reported invalid, with their geometric residual (method.md §2:
    # ~1,000 nT radial, ~2,700 nT cross-track on this orbit)
    geo = res.geometric_residual_nT
    assert geo is not None
    assert abs(geo[0]) < 50.0
    assert abs(geo[1]) > 1000.0  # cross-track (body y = -orbit normal)
    assert abs(geo[2]) > 200.0  # radial
    assert res.windows == 14
    assert_honest(res, truth)


def test_ep_day_igrf_reference_determines_all_axes() -> None:
    res, truth, _ = _run("ep_day", reference_mean="igrf")
    assert res.valid_axes.all()
    np.testing.assert_allclose(res.bias_nT, truth, atol=15.0)  # issue tolerance: 15 nT
    assert res.geometric_residual_nT is None
    assert res.residual_rms_nT is not None and res.residual_rms_nT < 60.0
    assert_honest(res, truth)


def test_quaternions_and_nominal_attitude_agree() -> None:
    sim = scenario("ep_day")
    nominal = dataclasses.replace(sim.telemetry, quat_wxyz=None)
    with_q, truth, _ = _run("ep_day", reference_mean="igrf")
    without, _, _ = _run("ep_day", tm=nominal, reference_mean="igrf")
    # 0.02 deg jitter on ~40,000 nT fields is ~14 nT per sample; averaged it is far smaller
    np.testing.assert_allclose(with_q.bias_nT, without.bias_nT, atol=3.0)
    assert_honest(without, truth)


def test_ephemeris_columns_and_tle_agree() -> None:
    sim = scenario("ep_day")
    no_eph = dataclasses.replace(sim.telemetry, r_km=None, v_km_s=None)
    a, _, _ = _run("ep_day", reference_mean="zero")
    b, _, _ = _run("ep_day", tm=no_eph, reference_mean="zero")
    np.testing.assert_allclose(a.bias_nT, b.bias_nT, atol=1e-6)


def test_short_single_mode_stretches_give_no_window() -> None:
    res, _, _ = _run("mixed_short", reference_mean="igrf")
    assert res.windows == 0
    assert not res.valid_axes.any()
    assert "reason" in res.diagnostics


def test_mixed_schedule_uses_only_whole_orbits_of_each_stretch() -> None:
    sim = scenario("mixed_long")
    ctx = Context(sim.telemetry, [sim.tle], _cfg())
    wins = find_windows(ctx)
    assert {w.mode for w in wins} == {"earth", "sun"}
    modes = ctx.tm.mode
    for w in wins:
        inside = (ctx.t >= w.start_unix) & (ctx.t <= w.end_unix)
        assert np.all(modes[inside] == w.mode), "a window crosses a mode change"
        assert 5800 < w.end_unix - w.start_unix < 6000  # one orbit of a 685 km SSO
    # 6 h EP blocks hold 3 whole orbits, 2 h SP blocks hold 1: 3 cycles a day
    assert sum(w.mode == "earth" for w in wins) == 9
    assert sum(w.mode == "sun" for w in wins) == 3
    res = estimate(sim.telemetry, [sim.tle], _cfg(reference_mean="igrf"))
    assert res.valid_axes.all()
    assert_honest(res, true_bias_at(sim.truth, res.epoch_unix))


def test_linear_drift_recovered_by_degree_one() -> None:
    res, truth, sim = _run("ep_drift", reference_mean="igrf", poly_degree=1)
    assert res.valid_axes.all()
    np.testing.assert_allclose(res.bias_nT, truth, atol=15.0)
    assert res.poly is not None and res.poly.degree == 1
    slope_per_day = res.poly.coefficients_nT[:, 1] * 86400.0
    np.testing.assert_allclose(slope_per_day, sim.truth["drift_nT_per_day"], atol=10.0)
    # the polynomial reproduces the truth over the whole validity range
    t = np.linspace(res.valid_from_unix, res.valid_to_unix, 7)
    want = np.array([true_bias_at(sim.truth, x) for x in t])
    np.testing.assert_allclose(res.poly.evaluate(t), want, atol=20.0)
    assert_honest(res, truth)
    # a constant fit to drifting data is biased at the epoch; its sigma must not hide that
    const, _, _ = _run("ep_drift", reference_mean="igrf", poly_degree=0)
    assert np.max(np.abs(const.bias_nT - truth)) > 25.0
    assert any(const.diagnostics["model_order"]["significant"])
    assert_honest(const, truth)


def test_mounting_matrix_results_in_magnetometer_frame() -> None:
    res, truth, _ = _run("ep_mounted", reference_mean="igrf")
    assert res.valid_axes.all()
    np.testing.assert_allclose(res.bias_nT, truth, atol=15.0)
    # with the zero reference only body x is determined; rotated 30 deg about z it mixes into
    # magnetometer x and y, so neither of them may be reported valid
    zero, _, _ = _run("ep_mounted", reference_mean="zero")
    assert not zero.valid_axes[0] and not zero.valid_axes[1]
    assert_honest(zero, truth)


def test_scale_errors_enter_sigma_and_are_measured() -> None:
    """Scale factors (1 %, -0.5 %, 0.8 %) shift the bias systematically without scattering the
    windows; the fitted field-proportional error D_hat recovers them (against a clean day, whose
    D_hat holds what the external field mimics) and predicts the shift they cause."""
    res, truth, sim = _run("ep_scale", reference_mean="igrf")
    clean, _, _ = _run("ep_day", reference_mean="igrf")
    fp = res.diagnostics["field_proportional"]
    d_hat = np.array(fp["D"]) - np.array(clean.diagnostics["field_proportional"]["D"])
    np.testing.assert_allclose(np.diag(d_hat), np.diag(sim.truth["scale_matrix"]), atol=1e-3)
    err = res.bias_nT - truth
    shift = np.array(res.diagnostics["field_proportional_shift_nT"])
    np.testing.assert_allclose(shift, err, atol=5.0)  # the predicted shift is the error
    assert res.valid_axes.all()
    assert_honest(res, truth, floor_nT=0.0)


@pytest.mark.parametrize(
    ("name", "reference_mean"),
    [("ep_misaligned", "igrf"), ("ep_misaligned", "zero"), ("sp_misaligned", "igrf")],
)
def test_misaligned_mounting_is_honest_without_a_floor(name: str, reference_mean: str) -> None:
    """A magnetometer mounted 1.05 deg off its configured (identity) mounting: the error that
    misalignment causes (50-150 nT here) is inside 3 sigma with no model-error floor."""
    sim = scenario(name)
    res = estimate(sim.telemetry, [sim.tle], _cfg(reference_mean=reference_mean))
    truth = true_bias_at(sim.truth, res.epoch_unix)
    assert res.valid_axes[0]  # along-track (zero) or every axis (igrf) stays determined
    if reference_mean == "igrf":
        assert res.valid_axes.all()
    err = res.bias_nT - truth
    assert np.max(np.abs(err)[res.valid_axes]) > 25.0  # the error is real
    assert_honest(res, truth, floor_nT=0.0)
    if name == "ep_misaligned" and reference_mean == "igrf":
        shift = np.array(res.diagnostics["field_proportional_shift_nT"])
        np.testing.assert_allclose(shift, err, atol=10.0)  # predicted from the residuals


def test_torquer_samples_are_excluded() -> None:
    sim = scenario("ep_day")
    base, _, _ = _run("ep_day", reference_mean="igrf")
    assert base.samples_rejected == int(sim.telemetry.mtq.sum())  # type: ignore[union-attr]
    # unflag them: the 3,000 nT disturbances now enter the averages and spoil the estimate
    unflagged = dataclasses.replace(sim.telemetry, mtq=None)
    spoiled, _, _ = _run("ep_day", tm=unflagged, reference_mean="igrf")
    assert np.max(np.abs(spoiled.bias_nT - base.bias_nT)) > 5.0


def test_sun_pointing_day_is_honest() -> None:
    for ref in ("zero", "igrf"):
        res, truth, _ = _run("sp_day", reference_mean=ref)
        assert_honest(res, truth)
    igrf, truth, _ = _run("sp_day", reference_mean="igrf")
    assert igrf.valid_axes.all()  # method.md §5: ~25 nT (external-field floor)
    np.testing.assert_allclose(igrf.bias_nT, truth, atol=40.0)


@pytest.mark.parametrize("preset", ["patent-claims", "patent-description", "physics"])
def test_presets_never_claim_undetermined_axes(preset: str) -> None:
    for name in ("ep_day", "mixed_long"):
        res, truth, _ = _run(name, gains=preset, reference_mean="zero")
        assert_honest(res, truth)


def test_explicit_gains_select_rows() -> None:
    res, _, _ = _run("ep_day", gains={"earth": [1, 0, 0], "sun": [0, 0, 0]}, reference_mean="igrf")
    assert res.valid_axes.tolist() == [True, False, False]
    assert set(res.diagnostics["rows"]["earth"]) == {"x"}


def test_single_orbit_is_not_enough_for_the_zero_reference() -> None:
    sim = scenario("ep_day")
    tm = sim.telemetry.select(sim.telemetry.time_unix < sim.telemetry.time_unix[0] + 6500.0)
    res = estimate(tm, [sim.tle], _cfg(reference_mean="zero"))
    # one orbit's along-track residual is ~150 nT (method.md §2): above the 50 nT threshold
    assert res.windows <= 1
    assert not res.valid_axes.any()


def test_result_fields_complete() -> None:
    res, _, _ = _run("ep_day")
    d = res.to_dict()
    for key in (
        "method",
        "bias_nT",
        "sigma_nT",
        "valid_axes",
        "geometric_residual_nT",
        "per_mode",
        "epoch",
        "valid_from",
        "valid_to",
        "poly",
        "samples_used",
        "samples_rejected",
        "windows",
        "residual_rms_nT",
        "config",
    ):
        assert key in d
    assert d["epoch"] == d["valid_to"]
    assert len(d["poly"]["coefficients_nT"]) == 3
    assert d["samples_used"] > 0.9 * d["samples_total"]
