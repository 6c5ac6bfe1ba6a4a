"""``estimate_all`` computes the geometry once for every method: one SGP4 propagation and one
IGRF-14 synthesis of the grid, and results identical (bit for bit) to each method run alone."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np
import pytest

import calib_core.context as context_mod
from calib_core import (
    EstimationConfig,
    SimulationSpec,
    estimate,
    estimate_all,
    iso_to_unix,
    schedule_for,
    simulate,
)


@pytest.mark.parametrize("per_mode", [False, True])
def test_estimate_all_shares_one_geometry(per_mode: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    sim = simulate(
        SimulationSpec(
            start_unix=iso_to_unix("2026-03-20T00:00:00Z"),
            hours=4.0,
            step_s=1.0,
            schedule=schedule_for("mixed"),
        )
    )
    tm = dataclasses.replace(sim.telemetry, r_km=None, v_km_s=None)  # SGP4 from the TLE
    cfg = EstimationConfig.from_dict({"estimation": {"per_mode": per_mode}})
    calls = {"propagate": 0, "igrf": 0}
    real_propagate, real_igrf = context_mod.ephemeris_states, context_mod._igrf_splines

    def propagate(*a: Any, **k: Any) -> Any:
        calls["propagate"] += 1
        return real_propagate(*a, **k)

    def igrf(*a: Any, **k: Any) -> Any:
        calls["igrf"] += 1
        return real_igrf(*a, **k)

    monkeypatch.setattr(context_mod, "ephemeris_states", propagate)
    monkeypatch.setattr(context_mod, "_igrf_splines", igrf)
    comp = estimate_all(tm, [sim.tle], cfg)
    assert set(comp.results) == {"orbit_geometry", "twostep", "attitude_ls"}
    assert calls == {"propagate": 1, "igrf": 1}
    for method, shared in comp.results.items():
        alone = estimate(tm, [sim.tle], cfg, method=method)
        assert np.array_equal(shared.bias_nT, alone.bias_nT, equal_nan=True), method
        assert np.array_equal(shared.sigma_nT, alone.sigma_nT, equal_nan=True), method
        assert shared.to_dict() == alone.to_dict(), method
    # each method alone computed its own (orbit_geometry's IGRF grid serves its checks of the
    # field-proportional errors and its residual RMS)
    assert calls["propagate"] == 4 and calls["igrf"] == 4


@pytest.mark.parametrize("per_mode", [False, True])
def test_estimate_all_side_by_side_equals_one_after_the_other(per_mode: bool) -> None:
    """The methods run in threads (``threads`` > 1) give exactly the results of running them
    one after the other (``threads=1``): the full sensor model, ``poly_degree: auto`` (memoised
    reductions, split-half checks) and SGP4 from the TLE."""
    sim = simulate(
        SimulationSpec(
            start_unix=iso_to_unix("2026-03-20T00:00:00Z"),
            hours=8.0,
            step_s=2.0,
            schedule=schedule_for("mixed", ep_hours=3.0, sp_hours=1.0),
            drift_nT_per_day=(40.0, -40.0, 40.0),
            temperature_amplitude_K=12.0,
            temperature_coeff_nT_per_K=(5.0, -5.0, 5.0),
            time_shift_s=0.3,
        )
    )
    tm = dataclasses.replace(sim.telemetry, r_km=None, v_km_s=None)
    cfg = EstimationConfig.from_dict(
        {
            "estimation": {
                "per_mode": per_mode,
                "poly_degree": "auto",
                "regressors": ["temperature"],
                "twostep": {"full": True},
                "attitude_ls": {"full": True, "time_shift": True},
            }
        }
    )
    threaded = estimate_all(dataclasses.replace(tm), [sim.tle], cfg, threads=3)
    sequential = estimate_all(dataclasses.replace(tm), [sim.tle], cfg, threads=1)
    assert set(threaded.results) == {"orbit_geometry", "twostep", "attitude_ls"}
    assert json.dumps(threaded.to_dict(), sort_keys=True) == json.dumps(
        sequential.to_dict(), sort_keys=True
    )
    for method, res in threaded.results.items():
        other = sequential.results[method]
        for field in ("bias_nT", "sigma_nT", "valid_axes"):
            a, b = getattr(res, field), getattr(other, field)
            assert a.tobytes() == b.tobytes(), (method, field)
