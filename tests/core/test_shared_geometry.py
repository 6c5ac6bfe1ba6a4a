"""``estimate_all`` computes the geometry once for every method: one SGP4 propagation and one
IGRF-14 synthesis of the grid, and results identical (bit for bit) to each method run alone."""

from __future__ import annotations

import dataclasses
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
    # each method alone computed its own (orbit_geometry needs no IGRF grid)
    assert calls["propagate"] == 4 and calls["igrf"] == 3
