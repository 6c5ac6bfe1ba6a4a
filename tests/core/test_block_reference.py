"""The companion estimators' reference field at the block rate (``calib_core._block_reference``:
IGRF-14 from the splines at each block's mean time, the exact mean rotation from the quaternion
products) against the same block means taken sample by sample, with IGRF-14 synthesised at
every sample; and ``poly_degree: "auto"`` reducing the data once for every degree it tries."""

from __future__ import annotations

import dataclasses
from functools import cache
from typing import Any

import numpy as np
import pytest

import calib_core.context as context_mod
import calib_core.orbit_geometry as og_mod
from calib_core import (
    EstimationConfig,
    Simulation,
    SimulationSpec,
    estimate,
    igrf_teme,
    schedule_for,
)
from calib_core import simulate as run_simulation
from calib_core._block_reference import IgrfSplines
from calib_core._drift import TAIL_FRACTIONS
from calib_core.context import Context
from tests.helpers.sim_cases import START


@cache
def _sim(schedule: str) -> Simulation:
    """A day at 1 Hz (5-sample blocks: the spread of a block's sample times is that of 10 Hz
    data), 1 % scale errors and a 0.3 s time-tag shift, so D and dt are determined."""
    return run_simulation(
        SimulationSpec(
            start_unix=START,
            hours=24.0,
            step_s=1.0,
            schedule=schedule_for(schedule),
            scale=((0.01, 0.002, 0.0), (0.002, -0.005, 0.001), (0.0, 0.001, 0.008)),
            time_shift_s=0.3,
        )
    )


def _sample_by_sample(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make every block fall outside the splines: block means of per-sample IGRF-14."""

    def none_inside(self: IgrfSplines, t_first: Any, *_a: Any) -> Any:
        k = np.asarray(t_first).size
        return (
            np.full((k, 3), np.nan),
            np.full(k, np.nan),
            np.full((k, 3), np.nan),
            np.zeros(k, dtype=bool),
        )

    monkeypatch.setattr(IgrfSplines, "at_blocks", none_inside)


@pytest.mark.parametrize("schedule", ["earth", "sun"])
def test_block_rate_reference_matches_sample_by_sample_means(
    schedule: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    sim = _sim(schedule)
    cfg = EstimationConfig.from_dict({})
    ctx = Context(sim.telemetry, [sim.tle], cfg)
    blocks = ctx.companion_blocks(0.2, attitude=True)
    fast = ctx.block_reference(blocks, attitude=True)
    assert fast.spline_blocks == len(blocks)
    _sample_by_sample(monkeypatch)
    exact = ctx.block_reference(blocks, attitude=True)
    assert exact.spline_blocks == 0
    assert fast.rows is not None and exact.rows is not None
    assert fast.b_body_nT is not None and exact.b_body_nT is not None
    # the mean rotation is exact (rounding only); the field in ECI, |B| and the body-frame
    # field to the spline's accuracy and the third-order terms of 5 s blocks (measured, EP:
    # ECI and |B| < 0.001 nT; body 0.08 nT with the covariance term, 0.28 nT without it)
    np.testing.assert_allclose(fast.rows, exact.rows, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.b_eci_nT, exact.b_eci_nT, rtol=0, atol=0.02)
    norm = np.sqrt(exact.h2_nT2)
    np.testing.assert_allclose(np.sqrt(fast.h2_nT2), norm, rtol=0, atol=0.02)
    np.testing.assert_allclose(fast.b_body_nT, exact.b_body_nT, rtol=0, atol=0.15)


def test_splines_at_any_samples_match_a_synthesis_at_each() -> None:
    """``IgrfSplines.at`` (orbit_geometry's checks of the field-proportional errors and its
    residual RMS read IGRF-14 through it) against ppigrf-checked ``igrf_teme`` at every
    sample: within 0.01 nT inside the splined stretches (measured: 0.0002 nT), exactly
    the synthesis outside them, NaN without a position."""
    sim = _sim("earth")
    ctx = Context(sim.telemetry, [sim.tle], EstimationConfig.from_dict({}))
    rng = np.random.default_rng(7)
    idx = np.sort(rng.choice(ctx.n, 5000, replace=False))
    t, r = ctx.t[idx], ctx.r_km[idx]
    got = ctx.igrf_field.at(t, r)
    direct = igrf_teme(r, t)
    assert np.max(np.abs(got - direct)) < 0.01
    # a time past the last stretch is synthesised, a sample without a position is NaN
    late_t = np.array([float(ctx.t[-1]) + 600.0])
    late = ctx.igrf_field.at(late_t, r[-1:])
    np.testing.assert_array_equal(late, igrf_teme(r[-1:], late_t))
    lost = ctx.igrf_field.at(t[:1], np.full((1, 3), np.nan))
    assert np.isnan(lost).all()


@pytest.mark.parametrize("method", ["twostep", "attitude_ls"])
def test_estimates_at_the_block_rate_equal_sample_by_sample_ones(
    method: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The fitted bias within 0.1 nT, D and dt within 2 % of their sigma (truth: the
    estimate from block means of per-sample reference fields; measured on this day: bias
    2e-4 nT, D 0.1 % and dt 3e-6 of their sigma)."""
    sim = _sim("earth")
    est: dict[str, Any] = {method: {"full": True}}
    if method == "attitude_ls":
        est[method]["time_shift"] = True
    cfg = EstimationConfig.from_dict({"estimation": est})
    tm = sim.telemetry
    fast = estimate(dataclasses.replace(tm), [sim.tle], cfg, method=method)
    _sample_by_sample(monkeypatch)
    exact = estimate(dataclasses.replace(tm), [sim.tle], cfg, method=method)
    assert fast.valid_axes.all() and exact.valid_axes.all()
    np.testing.assert_allclose(fast.bias_nT, exact.bias_nT, rtol=0, atol=0.1)
    np.testing.assert_allclose(fast.sigma_nT, exact.sigma_nT, rtol=1e-3)
    assert fast.scale is not None and exact.scale is not None
    d_sigma = np.asarray(exact.scale["sigma"])
    d_diff = np.abs(np.asarray(fast.scale["matrix"]) - np.asarray(exact.scale["matrix"]))
    assert np.all(d_diff <= 0.02 * d_sigma), d_diff / d_sigma
    if method == "attitude_ls":
        assert fast.time_shift_s is not None and exact.time_shift_s is not None
        dt_diff = abs(fast.time_shift_s["value"] - exact.time_shift_s["value"])
        assert dt_diff <= 0.02 * exact.time_shift_s["sigma"]
        assert abs(exact.time_shift_s["value"] - 0.3) <= 3 * exact.time_shift_s["sigma"]


@pytest.mark.parametrize("method", ["orbit_geometry", "twostep", "attitude_ls"])
def test_auto_degree_reduces_the_data_once(method: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every degree that "auto" tries is fitted to one reduction (windows or block means), and
    the result is the one the chosen degree gives when configured explicitly."""
    sim = _sim("earth")
    calls = {"windows": 0, "blocks": 0}
    real_windows, real_blocks = og_mod.find_windows, context_mod.make_blocks

    def windows(*a: Any, **k: Any) -> Any:
        calls["windows"] += 1
        return real_windows(*a, **k)

    def blocks(*a: Any, **k: Any) -> Any:
        calls["blocks"] += 1
        return real_blocks(*a, **k)

    monkeypatch.setattr(og_mod, "find_windows", windows)
    monkeypatch.setattr(context_mod, "make_blocks", blocks)
    cfg = EstimationConfig.from_dict(
        {"estimation": {"poly_degree": "auto", "orbit_geometry": {"reference_mean": "igrf"}}}
    )
    auto = estimate(sim.telemetry, [sim.tle], cfg, method=method)
    assert auto.poly is not None and auto.poly.degree_selection is not None
    tried = len(auto.poly.degree_selection["tested"]) + 1
    assert tried >= 2
    if method == "orbit_geometry":
        assert calls == {"windows": 1, "blocks": 0}
    else:  # the whole data, the two halves of the drift check and the latest stretches of
        # the latest-data check, once each
        assert calls == {"windows": 0, "blocks": 3 + len(TAIL_FRACTIONS)}
    chosen = auto.poly.degree_selection["chosen"]
    explicit = estimate(sim.telemetry, [sim.tle], cfg.with_degree(method, chosen), method=method)
    a, b = auto.to_dict(), explicit.to_dict()
    a["poly"].pop("degree_selection", None)
    b["poly"].pop("degree_selection", None)
    a.pop("config"), b.pop("config")
    assert a == b
