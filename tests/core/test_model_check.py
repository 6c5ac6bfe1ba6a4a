"""The companion estimators' model check on a short arc, where the data cannot determine D.

Half a day of 10 s samples at 1,195 km (60.7 deg): too short for the fit with D to tell a
0.76 % scale error or a 1.7 deg misalignment from zero (no term of D or of the rotation is 3
sigma from zero), yet the bias-only fit absorbs 100-400 nT of it. The bias change between the
two fits is added to sigma whether D is significant or not, so the error stays inside 3 sigma
(no model-error floor) or the axis is reported invalid.
"""

from __future__ import annotations

import numpy as np
import pytest

from calib_core import (
    EstimationConfig,
    Simulation,
    SimulationSpec,
    estimate,
    schedule_for,
    simulate,
    true_bias_at,
)
from tests.helpers.sim_cases import assert_honest

#: a rotation of about 1.7 deg (the measured field is rotated by its transpose)
MOUNT = np.array(
    [
        [9.99867430e-01, 1.62535281e-02, -9.72063580e-04],
        [-1.62252669e-02, 9.99575673e-01, 2.41912280e-02],
        [1.36484391e-03, -2.41722490e-02, 9.99706877e-01],
    ]
)
SCALE = (-0.00104, 0.007587, 0.006363)


def _half_day(**sensor: object) -> Simulation:
    return simulate(
        SimulationSpec(
            start_unix=1790435618.0,  # 2026-09-26
            hours=12.0,
            step_s=10.0,
            schedule=schedule_for("earth"),
            bias_nT=(-2707.45, 2995.06, 914.21),
            noise_nT=26.4,
            external_nT=17.5,
            jitter_deg=0.07,
            mtq_fraction=6e-05,
            altitude_km=1195.25,
            inclination_deg=60.719,
            ltan_hours=9.2,
            seed=5000,
            **sensor,  # type: ignore[arg-type]
        )
    )


@pytest.mark.parametrize(
    ("method", "sensor"),
    [
        ("twostep", {"scale": SCALE}),  # a scale error: |B| changes
        ("attitude_ls", {"mount": MOUNT}),  # a misalignment: TWOSTEP is blind to it
        ("attitude_ls", {"scale": SCALE}),
    ],
)
def test_undetermined_D_is_not_taken_for_no_D(method: str, sensor: dict[str, object]) -> None:
    sim = _half_day(**sensor)
    res = estimate(sim.telemetry, [sim.tle], EstimationConfig.from_dict({}), method)
    check = res.diagnostics["model_check"]
    truth_now = true_bias_at(sim.truth, res.epoch_unix)
    change = np.abs(np.array(check["bias_change_nT"][0]))
    # the scenario: no term of D (nor of the rotation) is significant, the change is large
    assert not check["D_significant"] and check["max_D_over_sigma"] < 3.0
    assert change.max() > 100.0
    assert check["added_to_sigma"]
    # the bias-only fit's error is real, and its sigma covers it
    plain_error = np.abs(res.bias_nT - truth_now)
    assert plain_error.max() > 90.0
    assert_honest(res, truth_now, floor_nT=0.0)
    # sigma carries the change: at least |change| on every valid axis
    valid = res.valid_axes
    np.testing.assert_array_less(change[valid] - 1e-6, res.sigma_nT[valid])


def test_a_well_determined_small_D_costs_little() -> None:
    """An ideal sensor on the same half day: the change is small, sigma grows by little."""
    sim = _half_day()
    res = estimate(sim.telemetry, [sim.tle], EstimationConfig.from_dict({}), "attitude_ls")
    check = res.diagnostics["model_check"]
    assert not check["D_significant"]
    assert res.valid_axes.all()
    assert_honest(res, true_bias_at(sim.truth, res.epoch_unix), floor_nT=0.0)
    np.testing.assert_array_less(res.sigma_nT, 3.0 * 26.4)
